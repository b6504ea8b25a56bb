"""``shapebench report RUN_DIR [RUN_DIR ...] --out DIR``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _run(args: argparse.Namespace) -> int:
    from shapebench.reports.report import write_report
    from shapebench.run.results import RunDirError

    out = Path(args.out) if args.out else Path(args.runs[0]) / "report"
    try:
        path = write_report(args.runs, out, title=args.title)
    except RunDirError as exc:
        sys.stderr.write(f"shapebench report: {exc}\n")
        return 2
    sys.stdout.write(f"{path}\n")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("report", help="HTML/Markdown comparison report of run(s)")
    parser.add_argument("runs", nargs="+", help="run directories (several are compared)")
    parser.add_argument("--out", help="output folder (default: RUN_DIR/report)")
    parser.add_argument("--title", default="shapebench report")
    parser.set_defaults(func=_run)
