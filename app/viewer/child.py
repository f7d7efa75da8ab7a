"""The embedded default: ``multical serve`` runs ``multical viewer`` as its child, one per
server however many uvicorn workers it forks, with a fresh random key that only the two of
them know (the workers inherit it in MULTICAL_VIEWER_URL / MULTICAL_VIEWER_SECRET)."""

from __future__ import annotations

import os
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path


class ViewerChildError(RuntimeError):
    pass


class ViewerChild:
    def __init__(self, host: str = "127.0.0.1") -> None:
        self.key = secrets.token_hex(32)
        self._dir = tempfile.TemporaryDirectory(prefix="multical-viewer-")
        self._port_file = Path(self._dir.name) / "port"
        env = {**os.environ, "MULTICAL_VIEWER_SECRET": self.key, "MULTICAL_VIEWER_URL": ""}
        self.proc = subprocess.Popen(
            [
                sys.executable, "-m", "multical.cli", "viewer", "--host", host, "--port", "0",
                "--port-file", str(self._port_file), "--parent-pid", str(os.getpid()),
            ],
            env=env,
        )  # fmt: skip
        self.host = host
        self.url = ""

    def wait_ready(self, timeout_s: float = 120.0) -> str:
        """The child's URL once it listens (it writes its port); ViewerChildError if it exits
        or takes longer."""
        deadline = time.monotonic() + timeout_s
        while not self._port_file.exists():
            if self.proc.poll() is not None:
                raise ViewerChildError(f"multical viewer exited with {self.proc.returncode}")
            if time.monotonic() > deadline:
                raise ViewerChildError(f"multical viewer did not listen in {timeout_s:g} s")
            time.sleep(0.05)
        self.url = f"http://{self.host}:{int(self._port_file.read_text())}"
        return self.url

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
        self._dir.cleanup()
