"""``shapebench score``: score another codebase's point maps under named protocols.

    shapebench score MAPS_DIR --dataset faust_r --data-root ../shared/data \\
        --protocol attentivefmaps --protocol ulrssm --out runs/theirs

reads one map per pair from ``MAPS_DIR`` (formats: :mod:`shapebench.map_files`), scores
the maps every protocol asks for, prints the mean per protocol and writes the usual run
directory (``scores``, ``curves``, ``pairs``, ``errors``, ``run.json``: ``shapebench
report OUT`` works on it). It is a run of the ``maps`` method: the same code scores the
harness's own maps (``shapebench run --export-maps`` writes them in the default form).
A pair of a protocol without a map, a malformed map (wrong length, index out of range)
or a file naming no pair of the dataset is listed in the output and in the errors table
and makes the exit status 1; the other pairs are scored.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shapebench.config import ConfigError, config_from_dict, parse_params
from shapebench.parallel import available_cores

EXIT_STATUS = """exit status:
  0  every pair of every protocol was scored
  1  some pairs were not (missing or malformed maps, files naming no pair): listed above
     and in OUT/errors.parquet; the others were scored
  2  nothing was scored (bad arguments, unknown dataset or protocol, no such folder)
"""


def score_config(args: argparse.Namespace) -> dict:
    """The run configuration of a ``score`` command (a ``maps`` method cell)."""
    params = {"folder": str(Path(args.maps_dir).resolve()), "format": args.format,
              "index_base": args.index_base,
              "direction": "reverse" if args.reverse else "forward", "mat_key": args.mat_key}
    if args.spectra:
        params["spectra"] = str(Path(args.spectra).resolve())
    dataset = {"name": args.dataset, "options": parse_params(args.option), "split": args.split,
               "train_split": args.split, "pairs": args.pairs}
    if args.data_root:
        dataset["root"] = args.data_root
    if args.n_pairs:
        dataset["n_pairs"] = args.n_pairs
    return {"name": "score", "seed": args.seed, "datasets": [dataset],
            "methods": [{"name": "maps", "params": params}], "metrics": ["geodesic_error"],
            "protocols": args.protocol or ["shapebench"], "max_queries": args.max_queries,
            "geodesic_method": args.geodesic_method, "report": False}


def _score(args: argparse.Namespace) -> int:
    from shapebench.runner import RunDirLocked, run_benchmark

    if not Path(args.maps_dir).is_dir():
        sys.stderr.write(f"shapebench score: {args.maps_dir}: no such folder\n")
        return 2
    try:
        config = config_from_dict(score_config(args), source="shapebench score")
        if args.jobs > 1:  # the protocols' full distance matrices, in parallel, into the cache
            from shapebench.pair import load_dataset_spec
            from shapebench.scoring import ScoringOptions, warm_distances

            spec = config.datasets[0]
            warm_distances(config.protocols, load_dataset_spec(spec),
                           ScoringOptions(split=spec.split), jobs=args.jobs)
        results = run_benchmark(config, args.out, overwrite=True, progress=not args.quiet)
    except (ConfigError, RunDirLocked) as exc:
        sys.stderr.write(f"shapebench score: {exc}\n")
        return 2
    scores = results.scores
    out = sys.stdout
    out.write(f"results in {args.out}\n")
    for protocol in config.protocols:
        rows = scores[(scores["metric"] == "mean_error") & (scores.get("protocol") == protocol)]
        if protocol == "shapebench":
            rows = rows[rows["normalization"] == "sqrt_area"]
        counts = scores[(scores["metric"] == "pairs_scored") & (scores.get("protocol") == protocol)]
        value = f"{100 * rows['value'].iloc[0]:.3f} x100" if len(rows) else "nothing scored"
        scored = f" ({int(counts['value'].iloc[0])} of {int(counts['n'].iloc[0])} pairs)" \
            if len(counts) else ""
        out.write(f"{protocol}: mean geodesic error {value}{scored}\n")
    errors = results.errors
    if len(errors):
        out.write(f"{len(errors)} problems (also in {Path(args.out) / 'errors.parquet'}):\n")
        for row in errors.itertuples():
            out.write(f"  {row.stage}: {row.error_type}: {row.message}\n")
        return 1
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "score", help="score point maps from files (another codebase's) under named protocols",
        description="Score one point map per pair, read from MAPS_DIR (SOURCE-TARGET.txt/.npy/"
                    ".mat: row i = the 0-based vertex of TARGET matched to vertex i of SOURCE), "
                    "under named protocols; writes a run directory.",
        epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("maps_dir", metavar="MAPS_DIR")
    parser.add_argument("--dataset", required=True, help="registered dataset name (faust_r, ...)")
    parser.add_argument("--data-root", help="root folder of the dataset's files")
    parser.add_argument("--option", action="append", metavar="NAME=VALUE",
                        help="a dataset loader option (repeatable), e.g. split=paper")
    parser.add_argument("--protocol", action="append", metavar="P",
                        help="a named protocol (repeatable): shapebench, ulrssm, "
                             "attentivefmaps, chen2018 (default shapebench)")
    parser.add_argument("--out", required=True, help="run directory to write")
    parser.add_argument("--format", default="auto", choices=("auto", "txt", "npy", "mat", "fmap"))
    parser.add_argument("--index-base", type=int, default=0, choices=(0, 1),
                        help="1 for 1-based files (MATLAB)")
    parser.add_argument("--reverse", action="store_true",
                        help="the file A-B holds, for each vertex of B, a vertex of A (ULRSSM's "
                             "p2p, AttentiveFMaps' pmap10)")
    parser.add_argument("--mat-key", default="p2p", help="the array of a .mat file (default p2p)")
    parser.add_argument("--spectra", help="fmap: folder of NAME.npy eigenvectors the maps use")
    parser.add_argument("--split", default="test", help="the split the pair rules pair")
    parser.add_argument("--pairs", default="all",
                        help="the shapebench protocol's pairs (dataset pair mode, default all)")
    parser.add_argument("--n-pairs", type=int, help="shapebench protocol: at most this many pairs")
    parser.add_argument("--max-queries", type=int, default=1000,
                        help="shapebench/chen2018 protocols: farthest-point queries per pair")
    parser.add_argument("--geodesic-method", default="fmm",
                        help="shapebench/chen2018 protocols: the geodesic solver")
    parser.add_argument("--seed", type=int, default=0, help="draws the farthest-point queries")
    parser.add_argument("--jobs", type=int, default=available_cores(),
                        help="processes computing the protocols' geodesic matrices the first "
                             "time (cached after; default: the available cores)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(func=_score)
