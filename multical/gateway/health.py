"""The bridge's health file (``[bridge] health_file``; ``multical gateway health`` prints it).

A JSON document, ``multical.gateway-health/1``, rewritten (atomically) whenever the PLC
session comes up or goes down, at every heartbeat and at each job's start and end:

- ``ok``: the PLC session is up and the service answers;
- ``warnings``: what the config waives, one line each (``plc.security = "None"``,
  ``plc.insecure_accept_any_server_certificate``);
- ``plc``: ``link`` (``connected`` | ``unreachable``), ``since``, ``refusal`` (the one line
  naming the setting when the PLC refuses the session, else null), ``last_error``,
  ``server_certificate`` (``pinned <path>`` or ``NOT PINNED``), ``connects``;
- ``service``: ``link`` (``reachable`` | ``unreachable``), ``last_answer_at``, ``stop_flag``,
  ``alarm_level``;
- ``job``: the job running (``job_id``, ``kind``, ``position``, ``targets``) or null;
- ``counters``: the bridge's counters since start.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

FORMAT = "multical.gateway-health/1"


def write_health(path: Path, doc: dict[str, Any]) -> None:
    """Replace the health file with ``doc`` (written aside, then renamed: never half read)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps({"format": FORMAT, **doc}, indent=1, default=str) + "\n")
    os.replace(tmp, path)


def read_health(path: Path) -> dict[str, Any]:
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{path} is not a {FORMAT} document")
    return doc


def health_lines(doc: dict[str, Any]) -> list[str]:
    """The health document as lines a person reads (``multical gateway health``)."""
    plc, svc = doc.get("plc", {}), doc.get("service", {})
    lines = [f"{'OK' if doc.get('ok') else 'NOT OK'} (updated {doc.get('updated_at')})"]
    lines += [f"WARNING: {w}" for w in doc.get("warnings", [])]
    lines.append(
        f"PLC {plc.get('endpoint')} ({plc.get('security')}): {plc.get('link')} since "
        f"{plc.get('since')}; server certificate {plc.get('server_certificate')}"
    )
    if plc.get("refusal"):
        lines.append(f"  refused: {plc['refusal']}")
    elif plc.get("last_error") and plc.get("link") != "connected":
        lines.append(f"  last error: {plc['last_error']}")
    lines.append(
        f"service {svc.get('url')}: {svc.get('link')}, last answer {svc.get('last_answer_at')}, "
        f"stop flag {svc.get('stop_flag')}, alarm level {svc.get('alarm_level')}"
    )
    job = doc.get("job")
    if job:
        lines.append(f"job {job.get('job_id')} {job.get('kind')} @{job.get('position')} running")
    return lines
