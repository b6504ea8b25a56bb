"""The ``shapebench`` command line.

Subcommands live next to the code they drive; each such module exposes
``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking
the parsed ``argparse.Namespace`` and returning an exit code). They are imported only
when the command line is built, so ``import shapebench`` stays light.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from shapebench._version import __version__

# Modules that contribute subcommands, in the order they appear in --help.
SUBCOMMAND_MODULES = (
    "shapebench.cli.info",
    "shapebench.datasets.cli",
    "shapebench.descriptors.cli",
    "shapebench.matching.cli",
    "shapebench.cli.match",
    "shapebench.cli.run",
    "shapebench.cli.score",
    "shapebench.cli.components",
    "shapebench.reports.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shapebench",
        description="Benchmark 3D shape descriptors and correspondence on deformable meshes.",
    )
    parser.add_argument("--version", action="version", version=f"shapebench {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v info, -vv debug)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):  # that part of the CLI is absent
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    _terminate_like_interrupt()
    from shapebench.geometry.bars import QUIET_ENV, set_quiet

    was_quiet = os.environ.get(QUIET_ENV)
    if getattr(args, "quiet", False):
        set_quiet(True)  # no bar anywhere, in the worker processes too
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    except Exception as exc:  # noqa: BLE001 - one or two lines; the traceback with -vv
        from shapebench.cli.failures import report

        message, status = report(exc, f"shapebench {args.command}", args.verbose)
        if args.verbose >= 2:
            logging.getLogger("shapebench").exception("shapebench %s failed", args.command)
        sys.stderr.write(message + "\n")
        return status
    finally:
        if was_quiet is None:
            os.environ.pop(QUIET_ENV, None)
        else:
            os.environ[QUIET_ENV] = was_quiet


def _terminate_like_interrupt() -> None:
    """Make SIGTERM (``kill``, a batch system's stop) unwind like Ctrl-C, so that the
    runner's clean-up runs: its worker processes are stopped and the run directory's lock
    released (finished cells are already on disk)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum, frame):  # noqa: ARG001 - the signal module's signature
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
