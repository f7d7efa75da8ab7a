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
server_certificate = "certs/plc.der"        # pin the PLC's certificate (recommended)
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
```
Relative paths are relative to the config file's folder. Errors name the key (``plc.security``).
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from multical.gateway.nodes import NAMESPACE_URI, NodeMap
from multical.measurement.errors import InputError
from multical.measurement.session import SENSOR_HALF_RANGE_MM

SECURITY_MODES = ("Basic256Sha256_SignAndEncrypt", "Basic256Sha256_Sign", "None")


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
    endpoint: str
    security: str = "Basic256Sha256_SignAndEncrypt"
    certificate: Path | None = None
    private_key: Path | None = None
    server_certificate: Path | None = None
    application_uri: str = "urn:multical:gateway"
    user: str | None = None
    password: str | None = None
    namespace_uri: str = NAMESPACE_URI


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


def _path(table: dict[str, Any], key: str, base: Path, where: str) -> Path | None:
    if key not in table:
        return None
    p = Path(str(table[key]))
    p = p if p.is_absolute() else base / p
    if key != "journal" and not p.exists():
        raise InputError(f"{where}.{key}", f"{p} does not exist")
    return p


def _timing(table: dict[str, Any]) -> Timing:
    known = {f.name for f in fields(Timing)}
    for k, v in table.items():
        if k not in known:
            raise InputError(f"timing.{k}", f"unknown; use one of {sorted(known)}")
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise InputError(f"timing.{k}", f"is {v!r}; give seconds > 0")
    return Timing(**{k: float(v) for k, v in table.items()})


def _plc(t: dict[str, Any], base: Path) -> PlcConfig:
    endpoint = str(t.get("endpoint", ""))
    if not endpoint.startswith("opc.tcp://"):
        raise InputError("plc.endpoint", f"{endpoint!r}: give opc.tcp://HOST:PORT")
    security = str(t.get("security", SECURITY_MODES[0]))
    if security not in SECURITY_MODES:
        raise InputError("plc.security", f"{security!r}: use one of {', '.join(SECURITY_MODES)}")
    plc = PlcConfig(
        endpoint,
        security,
        _path(t, "certificate", base, "plc"),
        _path(t, "private_key", base, "plc"),
        _path(t, "server_certificate", base, "plc"),
        str(t.get("application_uri", "urn:multical:gateway")),
        str(t["user"]) if "user" in t else None,
        _secret(t, "password", "plc"),
        str(t.get("namespace_uri", NAMESPACE_URI)),
    )
    if security != "None" and (plc.certificate is None or plc.private_key is None):
        raise InputError(
            "plc.certificate",
            f"{security} needs certificate and private_key (multical gateway make-cert DIR), "
            'or say security = "None"',
        )
    if plc.user is not None and plc.password is None:
        raise InputError("plc.password", "give password or password_env for the user")
    return plc


def load_config(path: str | Path) -> BridgeConfig:
    """Read and check a bridge config file (InputError names the key and the fix)."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InputError("--config", f"{p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError("--config", f"{p}: {exc}") from None
    base = p.parent
    svc = doc.get("service", {})
    url = str(svc.get("url", ""))
    if not url.startswith(("http://", "https://")):
        raise InputError("service.url", f"{url!r}: give the service's URL, e.g. http://host:8000")
    token = _secret(svc, "token", "service")
    if not token:
        raise InputError("service.token", "give token or token_env (the cell's gateway token)")
    job = doc.get("job", {})
    batch = job.get("batch_size", 10)
    if not (isinstance(batch, int) and batch >= 1):
        raise InputError("job.batch_size", f"is {batch!r}; give 1 or more")
    half = float(job.get("sensor_half_range_mm", SENSOR_HALF_RANGE_MM))
    n_axes = int(doc.get("robot", {}).get("axes", 6))
    return BridgeConfig(
        url=url,
        token=token,
        plc=_plc(doc.get("plc", {}), base),
        journal=_path(svc, "journal", base, "service"),
        give_up_s=float(svc.get("give_up_s", 600.0)),
        timing=_timing(doc.get("timing", {})),
        batch_size=batch,
        sensor_half_range_mm=half,
        nodes=NodeMap.from_table(doc.get("nodes", {}), n_axes),
    )
