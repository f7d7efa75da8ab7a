"""The compensation routes' bodies: JSON, CSV targets and controller program text, each
refused with a 422 that names the field (the CSV's line and column)."""

from __future__ import annotations

import csv
import io
from typing import Any

from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from app.errors import ProblemError
from app.programs.schemas import (
    MAX_TARGETS,
    ORIENTATION_FIELDS,
    POSITION_FIELDS,
    CompensateIn,
    ProgramFormat,
    ProgramIn,
    TargetIn,
)
from multical.compensation.programs import EXTENSIONS

CSV_OPTIONAL = ("name", *ORIENTATION_FIELDS)
JOINTS_MAX = 12


def parse_json(raw: bytes) -> CompensateIn:
    """The JSON body, or a 422 naming the field (``body.targets[3].x_mm``)."""
    try:
        return CompensateIn.model_validate_json(raw)
    except ValidationError as exc:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_context=False)]
        raise RequestValidationError(errors) from None


def parse_program_json(raw: bytes) -> ProgramIn:
    """The JSON body of a program upload, or a 422 naming the field."""
    try:
        return ProgramIn.model_validate_json(raw)
    except ValidationError as exc:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_context=False)]
        raise RequestValidationError(errors) from None


def decode_program(raw: bytes) -> str:
    """A ``text/plain`` program body as text, every byte kept (line endings too)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ProblemError(
            422, f"line {line}: the program is not UTF-8 text; save it as UTF-8", field="body"
        ) from None
    if not text.strip():
        raise ProblemError(422, "the program is empty", field="body")
    return text


def program_format(given: ProgramFormat | None, name: str, field: str) -> ProgramFormat:
    """The format given, else the one the file name's extension tells (``field`` names the
    format parameter in a refusal)."""
    if given is not None:
        return given
    dot = name.rfind(".")
    fmt = EXTENSIONS.get(name[dot:].lower()) if dot >= 0 else None
    if fmt is None:
        raise ProblemError(
            422,
            f"cannot tell the format of {name!r} from its extension "
            f"({', '.join(sorted(EXTENSIONS))}); give format rapid, krl or urscript",
            field=field,
        )
    return fmt


def _csv_problem(line: int, column: str, detail: str) -> ProblemError:
    return ProblemError(
        422, f"line {line}, column {column}: {detail}", field=f"body.line[{line}].{column}"
    )


def parse_csv(raw: bytes) -> list[TargetIn]:
    """Targets from CSV: header ``x_mm,y_mm,z_mm`` (any order), optionally ``roll_deg,
    pitch_deg,yaw_deg`` (all three), ``name`` and the seed joints ``j1_deg..jN_deg``. A
    refusal names the line (the header is line 1) and the column."""
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ProblemError(422, "the CSV body is not UTF-8 text", field="body") from None
    # newline="": a lone CR ends a line as LF and CRLF do (else csv.Error, a server error)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        rows = list(reader)
    except csv.Error as exc:  # e.g. a field over the reader's size limit
        raise ProblemError(
            422, f"line {reader.line_num}: the CSV cannot be read ({exc})", field="body"
        ) from None
    if not rows or not any(c.strip() for c in rows[0]):
        raise ProblemError(
            422, "the CSV is empty; its first line is the header x_mm,y_mm,z_mm", field="body"
        )
    header = [c.strip() for c in rows[0]]
    joints = [c for c in header if c.startswith("j") and c.endswith("_deg")]
    known = {*POSITION_FIELDS, *CSV_OPTIONAL, *(f"j{i}_deg" for i in range(1, JOINTS_MAX + 1))}
    for column in header:
        if column not in known:
            raise _csv_problem(
                1, column or "(empty)", "unknown column; the header takes x_mm,y_mm,z_mm, "
                "optionally roll_deg,pitch_deg,yaw_deg, name and j1_deg..jN_deg",
            )  # fmt: skip
    if len(set(header)) != len(header):
        twice = next(c for c in header if header.count(c) > 1)
        raise _csv_problem(1, twice, "the column appears twice")
    for column in POSITION_FIELDS:
        if column not in header:
            raise _csv_problem(1, column, "missing; the header needs x_mm,y_mm,z_mm")
    if any(c in header for c in ORIENTATION_FIELDS) and not all(
        c in header for c in ORIENTATION_FIELDS
    ):
        missing = next(c for c in ORIENTATION_FIELDS if c not in header)
        raise _csv_problem(1, missing, "missing; give roll_deg,pitch_deg,yaw_deg together")
    expected_joints = [f"j{i}_deg" for i in range(1, len(joints) + 1)]
    if sorted(joints) != sorted(expected_joints):
        raise _csv_problem(1, joints[0], f"seed joints must be {','.join(expected_joints)}")
    data = [(n, r) for n, r in enumerate(rows[1:], start=2) if any(c.strip() for c in r)]
    if not data:
        raise ProblemError(422, "the CSV has a header but no target", field="body")
    if len(data) > MAX_TARGETS:
        raise ProblemError(
            422,
            f"{len(data)} targets; at most {MAX_TARGETS} per request: split the file",
            field="body",
        )
    return [_csv_target(line, header, joints, row) for line, row in data]


def _csv_target(line: int, header: list[str], joints: list[str], row: list[str]) -> TargetIn:
    if len(row) != len(header):
        raise _csv_problem(
            line, header[min(len(row), len(header) - 1)],
            f"{len(row)} values for {len(header)} columns",
        )  # fmt: skip
    values: dict[str, Any] = {}
    for column, cell in zip(header, row, strict=True):
        cell = cell.strip()
        if column == "name":
            values["name"] = cell or None
            continue
        try:
            number = float(cell)
        except ValueError:
            unit = "deg" if column.endswith("_deg") else "mm"
            raise _csv_problem(
                line, column, f"{cell!r} is not a number; write it in {unit}, e.g. 812.5"
            ) from None
        if column in joints:
            continue
        values[column] = number
    if joints:
        values["seed_joints_deg"] = [float(row[header.index(f"j{i}_deg")]) for i in
                                     range(1, len(joints) + 1)]  # fmt: skip
    try:
        return TargetIn.model_validate(values)
    except ValidationError as exc:
        first = exc.errors(include_context=False)[0]
        column = str(first["loc"][0]) if first["loc"] else header[0]
        if column == "seed_joints_deg":
            column = f"j{int(first['loc'][1]) + 1}_deg" if len(first["loc"]) > 1 else "j1_deg"
        raise _csv_problem(line, column, first["msg"]) from None
