"""The demo's server: its data folder, environment, ``multical serve`` process and login."""

from __future__ import annotations

import json
import os
import shutil
import socket
from pathlib import Path

import httpx

from app.demo.console import DemoError, ok
from app.system.process import ProcessError, ServeProcess, run_multical

USERNAME = "demo"
MARKER = "demo-plant.json"
CLOCK_FILE = "clock.json"  # the plant's shared simulated clock (app.clock.SharedClock)


def prepare_data_dir(data_dir: Path) -> Path:
    """The demo's own folder: made if missing, a previous demo's replaced; anything else is
    refused (the demo never deletes data it did not make)."""
    data_dir = data_dir.resolve()
    if data_dir.exists():
        if not data_dir.is_dir():
            raise DemoError(f"--data-dir: {data_dir} is not a folder")
        if any(data_dir.iterdir()):
            if not (data_dir / MARKER).exists():
                raise DemoError(
                    f"--data-dir: {data_dir} holds files that are not a demo's; "
                    "give an empty or new folder"
                )
            shutil.rmtree(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    (data_dir / MARKER).write_text(json.dumps({"format": "multical.demo/1"}) + "\n")
    return data_dir


def port_free(port: int) -> bool:
    """Whether ``multical serve`` can bind the port now. With address reuse, as uvicorn binds:
    the sockets of a demo just stopped (TIME-WAIT) do not keep the port taken."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def service_env(data_dir: Path) -> dict[str, str]:
    """The embedded default in data_dir on the demo's clock, whatever the caller's environment
    points at."""
    env = dict(os.environ)
    for name in ("MULTICAL_DATABASE_URL", "MULTICAL_QUEUE_URL", "MULTICAL_HOST", "MULTICAL_PORT"):
        env.pop(name, None)
    env.update(
        MULTICAL_DATA_DIR=str(data_dir),
        MULTICAL_ENVIRONMENT="development",
        MULTICAL_WORKER="embedded",
        MULTICAL_CLOCK_FILE=str(data_dir / CLOCK_FILE),
    )
    return env


def multical(env: dict[str, str], *args: str, stdin: str = "") -> str:
    try:
        return run_multical(env, *args, stdin=stdin)
    except ProcessError as exc:
        raise DemoError(str(exc)) from None


class Server(ServeProcess):
    """``multical serve`` in its own session (Ctrl-C reaches the demo, which stops it)."""

    def __init__(self, env: dict[str, str], data_dir: Path, port: int) -> None:
        super().__init__(
            env, data_dir / "server.log", port, "--no-migrate", "--log-level", "warning",
            new_session=True,
        )  # fmt: skip

    def wait_healthy(self, timeout_s: float = 90.0) -> None:
        try:
            super().wait_healthy(timeout_s)
        except ProcessError as exc:
            raise DemoError(str(exc)) from None


def api_client(url: str, password: str) -> httpx.Client:
    """Log in as the demo admin (what a person does in the dashboard) and make an API token."""
    with httpx.Client(base_url=url, timeout=60) as browser:
        login = ok(browser.post("/api/v1/auth/login", json={
            "username": USERNAME, "password": password,
        }))  # fmt: skip
        token = ok(browser.post(
            "/api/v1/tokens", json={"name": "demo-plant"},
            headers={"X-CSRF-Token": login["csrf_token"]},
        ))["token"]  # fmt: skip
    return httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60)
