"""The bridge's configuration file (TOML; ``multical gateway opcua --config cell.toml``).

```toml
[service]
url = "http://127.0.0.1:8000"
token_env = "MULTICAL_GATEWAY_TOKEN"   # or token = "mcg_..."
journal = "cell.journal"               # the on-disk batch record (multical.cell.journal)
give_up_s = 600                        # retry one call this long (wall s), then carry on

[plc]
endpoint = "opc.tcp://127.0.0.1:4840"
security = "Basic256Sha256_SignAndEncrypt"  # "None" only when you mean it
certificate = "certs/client.der"            # multical gateway make-cert certs/
private_key = "certs/client.key.pem"
server_certificate = "certs/plc.der"        # pin the PLC's certificate (required, or:)
# insecure_accept_any_server_certificate = true  # a bench only: any server gets the password
application_uri = "urn:multical:gateway"    # as in the client certificate
user = "multical"
password_env = "MULTICAL_OPCUA_PASSWORD"    # or password = "..."

[timing]   # wall seconds
heartbeat_s = 5.0
poll_s = 5.0
move_timeout_s = 120.0
handshake_timeout_s = 10.0
plc_lost_timeout_s = 300.0
reconnect_s = 1.0
watchdog_s = 1.0
publish_ms = 50
clock_tolerance_s = 2.0

[job]
batch_size = 10
sensor_half_range_mm = 15.0

[nodes]    # any signal of multical.gateway.nodes.NodeMap, by dotted path or NodeId

[bridge]
health_file = "cell.health.json"       # default: <config>.health.json beside the config
```
Relative paths are relative to the config file's folder. Errors name the key (``plc.security``);
every error of a file is reported at once (:class:`ConfigErrors`).

Sign and Sign & Encrypt need the PLC's certificate pinned (``server_certificate``): without a
pin the bridge would open a session with whatever server answers at the endpoint and give it
the PLC user's password. ``insecure_accept_any_server_certificate = true`` waives that, in so
many words; the bridge then says so at start, on every connect and in its health file.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

from multical.gateway.nodes import NAMESPACE_URI, NodeMap
from multical.measurement.errors import InputError
from multical.measurement.session import SENSOR_HALF_RANGE_MM

SECURITY_MODES = ("Basic256Sha256_SignAndEncrypt", "Basic256Sha256_Sign", "None")
INSECURE_ANY_CERT = "plc.insecure_accept_any_server_certificate"

T = TypeVar("T")


class ConfigErrors(InputError):
    """Every error of one config file (``errors``, each naming its key), reported at once."""

    def __init__(self, path: Path, errors: list[InputError]) -> None:
        lines = "\n".join(f"  {e}" for e in errors)
        n = len(errors)
        super().__init__("--config", f"{path}: {n} error{'s' if n > 1 else ''}:\n{lines}")
        self.errors = errors


@dataclass(frozen=True)
class Timing:
    """Wall seconds (see the module doc); all > 0."""

    heartbeat_s: float = 5.0
    poll_s: float = 5.0
    move_timeout_s: float = 120.0
    handshake_timeout_s: float = 10.0
    plc_lost_timeout_s: float = 300.0
    reconnect_s: float = 1.0
    watchdog_s: float = 1.0
    publish_ms: float = 50.0
    clock_tolerance_s: float = 2.0


@dataclass(frozen=True)
class PlcConfig:
    """The PLC's endpoint and how the bridge proves who it is and checks who the PLC is.

    A secured session (Sign, Sign & Encrypt) needs ``server_certificate`` (the pin) unless
    ``insecure_accept_any_server_certificate`` says otherwise (InputError names the key)."""

    endpoint: str
    security: str = "Basic256Sha256_SignAndEncrypt"
    certificate: Path | None = None
    private_key: Path | None = None
    server_certificate: Path | None = None
    application_uri: str = "urn:multical:gateway"
    user: str | None = None
    password: str | None = None
    namespace_uri: str = NAMESPACE_URI
    insecure_accept_any_server_certificate: bool = False

    def __post_init__(self) -> None:
        if self.security == "None":
            return
        if self.server_certificate is None and not self.insecure_accept_any_server_certificate:
            raise InputError(
                "plc.server_certificate",
                "not given: without the PLC's certificate pinned the bridge would give the PLC "
                "password to any server at the endpoint; export the PLC's server certificate "
                f"and give its path, or (a bench only) set {INSECURE_ANY_CERT} = true",
            )
        if self.server_certificate is not None and self.insecure_accept_any_server_certificate:
            raise InputError(
                INSECURE_ANY_CERT,
                "is true but plc.server_certificate pins a certificate: remove one of them",
            )

    def warnings(self) -> list[str]:
        """What this config waives, one line each (logged at start, in the health file)."""
        if self.security == "None":
            return [
                'plc.security = "None": no signing, no encryption: the PLC password and every '
                "value cross the network in clear, and any server at the endpoint is accepted"
            ]
        if self.insecure_accept_any_server_certificate:
            return [
                f"{INSECURE_ANY_CERT} = true: the PLC's certificate is not checked: any server "
                f"at {self.endpoint} is accepted and given the PLC password; pin it with "
                "plc.server_certificate"
            ]
        return []


@dataclass(frozen=True)
class BridgeConfig:
    url: str
    token: str
    plc: PlcConfig
    journal: Path | None = None
    give_up_s: float = 600.0
    timing: Timing = field(default_factory=Timing)
    batch_size: int | None = 10
    sensor_half_range_mm: float = SENSOR_HALF_RANGE_MM
    nodes: NodeMap = field(default_factory=NodeMap)
    health_file: Path | None = None


class _Checker:
    """Collects the errors of one file (``check`` runs a part, keeps its InputError)."""

    def __init__(self) -> None:
        self.errors: list[InputError] = []

    def check(self, fn: Callable[[], T], default: T) -> T:
        try:
            return fn()
        except ConfigErrors as exc:
            self.errors += exc.errors
        except InputError as exc:
            self.errors.append(exc)
        return default


def _secret(table: dict[str, Any], key: str, where: str) -> str | None:
    if key in table:
        return str(table[key])
    env = table.get(f"{key}_env")
    if env is None:
        return None
    value = os.environ.get(str(env), "")
    if not value:
        raise InputError(f"{where}.{key}_env", f"the environment variable {env} is not set")
    return value


def _path(
    table: dict[str, Any], key: str, base: Path, where: str, must_exist: bool = True
) -> Path | None:
    if key not in table:
        return None
    p = Path(str(table[key]))
    p = p if p.is_absolute() else base / p
    if must_exist and not p.exists():
        raise InputError(f"{where}.{key}", f"{p} does not exist (relative paths start at {base})")
    return p


def _timing(table: dict[str, Any]) -> Timing:
    known = {f.name for f in fields(Timing)}
    errors: list[InputError] = []
    for k, v in table.items():
        if k not in known:
            errors.append(InputError(f"timing.{k}", f"unknown; use one of {sorted(known)}"))
        elif isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            errors.append(InputError(f"timing.{k}", f"is {v!r}; give seconds > 0"))
    if errors:
        raise ConfigErrors(Path("timing"), errors)
    return Timing(**{k: float(v) for k, v in table.items()})


def _plc(t: dict[str, Any], base: Path) -> PlcConfig:
    c = _Checker()
    endpoint = str(t.get("endpoint", ""))
    if not endpoint.startswith("opc.tcp://"):
        c.errors.append(InputError("plc.endpoint", f"{endpoint!r}: give opc.tcp://HOST:PORT"))
    security = str(t.get("security", SECURITY_MODES[0]))
    if security not in SECURITY_MODES:
        c.errors.append(
            InputError("plc.security", f"{security!r}: use one of {', '.join(SECURITY_MODES)}")
        )
    insecure = t.get("insecure_accept_any_server_certificate", False)
    if not isinstance(insecure, bool):
        c.errors.append(InputError(INSECURE_ANY_CERT, f"is {insecure!r}; give true or false"))
        insecure = False
    paths: dict[str, Path | None] = {}
    for k in ("certificate", "private_key", "server_certificate"):
        paths[k] = _path(t, k, base, "plc", must_exist=False)
        c.check(lambda k=k: _path(t, k, base, "plc"), None)  # type: ignore[misc]
    password = c.check(lambda: _secret(t, "password", "plc"), None)
    user = str(t["user"]) if "user" in t else None
    if security != "None" and security in SECURITY_MODES:
        for k in ("certificate", "private_key"):
            if k not in t:
                c.errors.append(InputError(
                    f"plc.{k}",
                    f"{security} needs certificate and private_key (multical gateway make-cert "
                    'DIR), or say security = "None"',
                ))  # fmt: skip
    if user is not None and password is None and "password_env" not in t:
        c.errors.append(InputError("plc.password", "give password or password_env for the user"))
    plc = c.check(
        lambda: PlcConfig(
            endpoint,
            security,
            paths["certificate"],
            paths["private_key"],
            paths["server_certificate"],
            str(t.get("application_uri", "urn:multical:gateway")),
            user,
            password,
            str(t.get("namespace_uri", NAMESPACE_URI)),
            insecure,
        ),
        None,
    )
    if c.errors or plc is None:
        raise ConfigErrors(Path("plc"), c.errors)
    return plc


def _service(svc: dict[str, Any], c: _Checker) -> tuple[str, str]:
    url = str(svc.get("url", ""))
    if not url.startswith(("http://", "https://")):
        c.errors.append(
            InputError("service.url", f"{url!r}: give the service's URL, e.g. http://host:8000")
        )
    token = c.check(lambda: _secret(svc, "token", "service"), None)
    if not token and "token_env" not in svc:
        c.errors.append(
            InputError("service.token", "give token or token_env (the cell's gateway token)")
        )
    return url, token or ""


def load_config(path: str | Path) -> BridgeConfig:
    """Read and check a bridge config file: :class:`ConfigErrors` lists every bad key with
    its fix (an unreadable file: InputError on ``--config``)."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InputError("--config", f"{p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError("--config", f"{p}: {exc}") from None
    base = p.parent
    c = _Checker()
    known = {"service", "plc", "timing", "job", "nodes", "robot", "bridge"}
    for k in doc:
        if k not in known:
            c.errors.append(InputError(k, f"unknown table; use one of {sorted(known)}"))
    svc = doc.get("service", {})
    url, token = _service(svc, c)
    job = doc.get("job", {})
    batch = job.get("batch_size", 10)
    if isinstance(batch, bool) or not (isinstance(batch, int) and batch >= 1):
        c.errors.append(InputError("job.batch_size", f"is {batch!r}; give 1 or more"))
    half = job.get("sensor_half_range_mm", SENSOR_HALF_RANGE_MM)
    if isinstance(half, bool) or not (
        isinstance(half, int | float) and math.isfinite(half) and half > 0
    ):
        c.errors.append(InputError("job.sensor_half_range_mm", f"is {half!r}; give mm > 0"))
    n_axes = doc.get("robot", {}).get("axes", 6)
    if isinstance(n_axes, bool) or not (isinstance(n_axes, int) and n_axes >= 1):
        c.errors.append(InputError("robot.axes", f"is {n_axes!r}; give the number of axes"))
        n_axes = 6
    plc = c.check(lambda: _plc(doc.get("plc", {}), base), None)
    journal = c.check(lambda: _path(svc, "journal", base, "service", must_exist=False), None)
    give_up = svc.get("give_up_s", 600.0)
    if isinstance(give_up, bool) or not (isinstance(give_up, int | float) and give_up >= 0):
        c.errors.append(InputError("service.give_up_s", f"is {give_up!r}; give seconds >= 0"))
    timing = c.check(lambda: _timing(doc.get("timing", {})), Timing())
    nodes = NodeMap.from_table(doc.get("nodes", {}), n_axes, c.errors)
    bridge = doc.get("bridge", {})
    health = (
        c.check(lambda: _path(bridge, "health_file", base, "bridge", must_exist=False), None)
        or base / f"{p.stem}.health.json"
    )
    if c.errors or plc is None:
        raise ConfigErrors(p, c.errors)
    return BridgeConfig(
        url=url,
        token=token,
        plc=plc,
        journal=journal,
        give_up_s=float(give_up),
        timing=timing,
        batch_size=int(batch),
        sensor_half_range_mm=float(half),
        nodes=nodes,
        health_file=health,
    )
