"""``multical report RESULT.json [VALIDATION.csv] -o report.html``."""

from __future__ import annotations

import argparse

from multical.cli import render
from multical.identify.result import load_result
from multical.io.csvfiles import read_validation_csv
from multical.report.html import accuracy_report, write_report


def cmd_report(args: argparse.Namespace) -> int:
    result = load_result(args.result)
    validation = None
    if args.validation:
        validation = read_validation_csv(args.validation, result.robot.n_joints)
    write_report(args.output, accuracy_report(result, validation))
    render.console().print(f"wrote the accuracy report to {args.output}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    r = sub.add_parser("report", help="one self-contained HTML accuracy report")
    r.add_argument("result", help="multical.result/1 JSON file")
    r.add_argument("validation", nargs="?", help="CSV with j1_deg..jN_deg,x_mm,y_mm,z_mm")
    r.add_argument("-o", "--output", required=True, help="HTML file to write")
    r.set_defaults(func=cmd_report)
