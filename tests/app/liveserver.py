"""A real ``multical serve`` (uvicorn) in a subprocess on a free 127.0.0.1 port."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

SECRET = "live-test-secret-0123456789"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def service_env(database_url: str, data_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        MULTICAL_DATABASE_URL=database_url,
        MULTICAL_DATA_DIR=str(data_dir),
        MULTICAL_ENVIRONMENT="test",
        MULTICAL_SECRET_KEY=SECRET,
    )
    return env


def multical(env: dict[str, str], *args: str, stdin: str = "") -> str:
    out = subprocess.run(
        [sys.executable, "-m", "multical.cli", *args],
        env=env,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, (args, out.stdout, out.stderr)
    return out.stdout.strip()


class LiveServer:
    def __init__(
        self, database_url: str, data_dir: Path, workers: int = 1, port: int | None = None
    ) -> None:
        self.env = service_env(database_url, data_dir)
        self.port = port or free_port()  # the same port again: a server restarted in place
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = data_dir / f"server-{self.port}.log"
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen(
                [
                    sys.executable, "-m", "multical.cli", "serve",
                    "--port", str(self.port), "--workers", str(workers),
                    "--log-level", "warning",
                ],
                env=self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )  # fmt: skip
        self._wait()

    def _wait(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()[-2000:]}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"server did not answer in {timeout_s} s: {self.log.read_text()}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
