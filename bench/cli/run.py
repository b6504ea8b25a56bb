"""``shapebench run``: run (or resume) a benchmark matrix and write its report."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from shapebench.evaluation.config import (
    BenchmarkConfig,
    ComponentSpec,
    ConfigError,
    DatasetSpec,
    builtin_config_path,
    load_config,
    parse_params,
)

logger = logging.getLogger(__name__)


def resolve_config(arg: str | None) -> tuple[BenchmarkConfig, str]:
    """A config from a path, or the name of a built-in one (default ``quick``)."""
    if arg is None:
        return load_config(builtin_config_path("quick")), "quick"
    path = Path(arg)
    if path.suffix == ".toml" or path.exists():
        if not path.exists() and (Path(__file__).parents[1] / "configs" / path.name).is_file():
            path = Path(__file__).parents[1] / "configs" / path.name  # configs/paper.toml from elsewhere
        return load_config(path), path.stem
    return load_config(builtin_config_path(arg)), arg


def apply_overrides(config: BenchmarkConfig, args: argparse.Namespace) -> BenchmarkConfig:
    """Command-line flags replace the corresponding parts of the configuration."""
    if args.dataset:
        config.datasets = [DatasetSpec(name=name, root=args.data_root) for name in args.dataset]
    elif args.data_root:
        for spec in config.datasets:
            if spec.name != "synthetic" and spec.root is None:
                spec.root = args.data_root
    if args.descriptor:
        params = parse_params(args.param)
        config.descriptors = [ComponentSpec(name=name, params=dict(params)) for name in args.descriptor]
    if args.matcher:
        config.matchers = [ComponentSpec(name=name) for name in args.matcher]
        for spec in config.descriptors:  # the matchers named here replace the pipelines too
            spec.matchers = None
    if args.method is not None:  # "--method none" runs no end-to-end method
        config.methods = [ComponentSpec(name=name) for name in args.method if name != "none"]
    if args.seed is not None:
        config.seed = args.seed
    if args.seeds is not None:  # a part of a seeds axis: the same cells as the whole
        config.seeds = args.seeds
    if args.plugin:
        config.plugins = list(config.plugins) + list(args.plugin)
    if args.n_pairs is not None:
        for spec in config.datasets:
            spec.n_pairs = args.n_pairs
    if getattr(args, "export_maps", False):
        config.export_maps = True
    if getattr(args, "protocol", None):
        from shapebench.evaluation.protocols import UnknownProtocolError, get_protocol

        try:
            config.protocols = list(dict.fromkeys(get_protocol(p).name for p in args.protocol))
        except UnknownProtocolError as exc:
            raise ConfigError(f"--protocol: {exc.args[0]}") from None
    return config


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of seeds: {text!r} (write 0 or 0,1,2)") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"not a list of seeds >= 0: {text!r}")
    return seeds


def _run(args: argparse.Namespace) -> int:
    from shapebench.kinds.table import register_plugin
    from shapebench.run.runner import RunDirLocked, run_benchmark

    try:
        config, name = resolve_config(args.config)
        config = apply_overrides(config, args)
    except ConfigError as exc:
        sys.stderr.write(f"shapebench run: {exc}\n")
        return 2
    if args.quiet:
        import os

        os.environ["TQDM_DISABLE"] = "1"  # silences the descriptors' progress bars too
    try:
        for target in config.plugins:
            register_plugin(target)
    except (ImportError, ValueError, TypeError) as exc:  # PluginLoadError is an ImportError
        sys.stderr.write(f"shapebench run: plugin: {exc}\n")
        return 2
    out = Path(args.out) if args.out else Path("runs") / name
    try:
        results = run_benchmark(config, out, overwrite=args.overwrite, jobs=args.jobs,
                                scheduler=args.scheduler,
                                progress="cells" if args.quiet else True,  # a line per cell
                                cell_timeout=args.cell_timeout,
                                lock_timeout=None if args.wait else 0,
                                fits_only=args.fits_only)
    except (RunDirLocked, ConfigError) as exc:  # PlanError: unknown name, found before any work
        sys.stderr.write(f"shapebench run: {exc}\n")
        return 2
    except Exception as exc:  # a dataset, mesh or --out problem: cells never raise, so
        from shapebench.cli.failures import explain  # it came before any cell ran

        if explain(exc) is None:
            raise
        logger.debug("shapebench run stopped before any cell ran", exc_info=True)
        sys.stderr.write(f"shapebench run: {explain(exc)}\n")
        return 2
    if args.fits_only:
        fits = results.meta.get("fits", {})
        for fit_id, status in fits.items():
            sys.stdout.write(f"fit {fit_id}: {status}\n")
        sys.stdout.write(f"{len(fits)} fits, no cell run (--fits-only); models in {out / 'models'}\n")
        return 1 if any(str(v).startswith("failed") for v in fits.values()) else 0
    sys.stdout.write(f"results in {out}\n")
    for item in results.meta.get("absent_datasets", []):
        sys.stdout.write(f"absent: {item['label']} ({item['name']}): {item['reason']}\n")
    from shapebench.reports.report import console_summary

    sys.stdout.write(console_summary(results))
    failed = results.meta.get("failed_cells", [])
    n_cells = len(results.meta.get("cells", []))
    if failed:
        sys.stdout.write(f"{len(failed)} of {n_cells} cells failed; see {out / 'errors.parquet'}\n")
    if config.report and not args.no_report:
        try:
            from shapebench.reports.report import write_report
        except ImportError:
            logger.info("report module not available; skipping the report")
        else:
            path = write_report([out], out / "report")
            sys.stdout.write(f"report: {path}\n")
    return 1 if failed else 0


EXIT_STATUS = """exit status:
  0  every cell finished
  1  the run finished but some cells failed (error rows in errors.parquet; a re-run
     retries them)
  2  nothing was run: invalid configuration, unknown name or parameter, or the run
     directory is in use by another run
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="run the benchmark matrix (default: the quick synthetic matrix)",
        description="Run or resume a benchmark matrix. Finished cells in --out are skipped "
                    "(when their data, versions and files still match).",
        epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", help="TOML file, or a built-in name (quick, paper, ...)")
    parser.add_argument("--out", help="run directory (default: runs/<config name>)")
    parser.add_argument("--jobs", type=int, help="local worker processes")
    parser.add_argument("--scheduler", help="Dask scheduler address, or 'local'")
    parser.add_argument("--overwrite", action="store_true", help="recompute finished cells")
    parser.add_argument("--wait", action="store_true",
                        help="if another run is using --out, wait for it (default: exit 2)")
    parser.add_argument("--cell-timeout", type=float, metavar="SECONDS",
                        help="a cell running longer becomes an error row (default: the "
                             "config's cell_timeout, else none)")
    parser.add_argument("--dataset", action="append", help="replace the config's datasets")
    parser.add_argument("--data-root", help="root folder of real datasets")
    parser.add_argument("--root", dest="data_root", help=argparse.SUPPRESS)  # alias
    parser.add_argument("--descriptor", action="append",
                        help="replace the config's descriptors (repeatable); the config's "
                             "end-to-end methods (rf, cn) still run: add --method none to drop them")
    parser.add_argument("--param", action="append",
                        help="NAME=VALUE for --descriptor (a TOML value; a bare word is a string)")
    parser.add_argument("--matcher", action="append", help="replace the config's matchers")
    parser.add_argument("--method", action="append",
                        help="replace the config's end-to-end methods (rf, cn; repeatable); "
                             "'none' for no method")
    parser.add_argument("--plugin", action="append",
                        help="module:Class or path/to/file.py:Class plugin of any kind "
                             "(descriptor, matcher, metric, method, dataset loader: read from "
                             "its base class), registered under its info.name (also in the "
                             "worker processes)")
    parser.add_argument("--n-pairs", type=int, help="evaluate at most this many pairs")
    parser.add_argument("--seed", type=int, help="the configuration's seed (it also draws "
                        "the evaluation pairs)")
    parser.add_argument("--seeds", type=_seed_list, metavar="S[,S...]",
                        help="replace the configuration's replicate seeds, e.g. 0 or 1,2 (the "
                             "cells are those of the whole axis: a later run with all seeds "
                             "reuses them)")
    parser.add_argument("--export-maps", action="store_true",
                        help="write each pair's point map to OUT/maps/<map id>/SOURCE-TARGET.npy "
                             "(row i: the 0-based target vertex of source vertex i; "
                             "`shapebench score` reads them; a later run reuses them)")
    parser.add_argument("--protocol", action="append", metavar="P",
                        help="replace the config's protocols (repeatable): shapebench, ulrssm, "
                             "attentivefmaps, chen2018")
    parser.add_argument("--no-report", action="store_true")
    parser.add_argument("--fits-only", action="store_true",
                        help="train the fits the cells need (into the fit cache), run no cell")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress line: one line per finished fit and cell (as when "
                             "the output is not a terminal)")
    parser.set_defaults(func=_run)
