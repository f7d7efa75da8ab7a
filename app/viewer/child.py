"""The embedded default: ``multical serve`` runs ``multical viewer`` as its child, one per
server however many uvicorn workers it forks, with a fresh random key that only the two of
them know (the workers inherit both in MULTICAL_VIEWER_URL / MULTICAL_VIEWER_SECRET).

The server does not wait for the child: the port is chosen here (a free one, bound and
released; the child refuses to run on any other), and the proxy retries its first connection
while the child starts (app.viewer.endpoints)."""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys


def free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class ViewerChild:
    def __init__(self, host: str = "127.0.0.1") -> None:
        self.key = secrets.token_hex(32)
        port = free_port(host)
        self.url = f"http://{host}:{port}"
        env = {**os.environ, "MULTICAL_VIEWER_SECRET": self.key, "MULTICAL_VIEWER_URL": ""}
        self.proc = subprocess.Popen(
            [
                sys.executable, "-m", "multical.cli", "viewer", "--host", host,
                "--port", str(port), "--parent-pid", str(os.getpid()),
            ],
            env=env,
        )  # fmt: skip

    def env(self) -> dict[str, str]:
        return {"MULTICAL_VIEWER_URL": self.url, "MULTICAL_VIEWER_SECRET": self.key}

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
