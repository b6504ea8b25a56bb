"""``shapebench score``: score another codebase's point maps under named protocols.

    shapebench score MAPS_DIR --dataset faust_r --data-root ../shared/data \\
        --protocol attentivefmaps --protocol ulrssm --out runs/theirs

reads one map per pair from ``MAPS_DIR`` (formats: :mod:`shapebench.evaluation.map_files`), scores
the maps every protocol asks for, prints the mean per protocol and writes the usual run
directory (``scores``, ``curves``, ``pairs``, ``errors``, ``run.json``: ``shapebench
report OUT`` works on it). It is a run of the ``maps`` method: the same code scores the
harness's own maps (``shapebench run --export-maps`` writes them in the default form).
Every protocol, the default included, scores the maps that are there. A pair without a
map, a malformed map (wrong length, index out of range, a ``.npy`` header of another
shape) or a file naming no pair of the dataset is a row of ``OUT/errors.parquet`` and
makes the exit status 1. The output stays short whatever is missing (at most
:data:`MAX_LINES` lines): a line per protocol, the count of problems by kind, the first
few, and where the full list is. Files that hold a protocol's pairs in the other
direction are said so in one line. ``--pairs given`` scores exactly the files' pairs,
under each named protocol's geodesics and normalisation (protocol ``NAME@given``, whose
pairs differ from the published rows').
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shapebench.core.parallel import available_cores
from shapebench.evaluation.config import ConfigError, config_from_dict, parse_params
from shapebench.evaluation.protocols import GIVEN_PAIRS

#: The most lines ``score`` prints (the full list of problems is in ``errors.parquet``).
MAX_LINES = 15
#: Problems shown one by one.
SHOWN_PROBLEMS = 4

EXIT_STATUS = """exit status:
  0  every pair of every protocol was scored
  1  some pairs were not (missing or malformed maps, files naming no pair): listed above
     and in OUT/errors.parquet; the others were scored
  2  nothing was scored (bad arguments, unknown dataset or protocol, no such folder)
"""


def given_pairs(folder: Path, dataset) -> list[list[str]]:
    """The pairs the map files of ``folder`` name (``SOURCE-TARGET.ext``), sorted."""
    from shapebench.evaluation.map_files import map_extensions, pair_of_file

    names = {record.name for record in dataset.records}
    found = {pair_of_file(path, names) for path in folder.iterdir()
             if path.suffix in map_extensions() and not path.name.startswith(".")}
    return [list(pair) for pair in sorted(p for p in found if p is not None)]


def score_config(args: argparse.Namespace, dataset=None) -> dict:
    """The run configuration of a ``score`` command (a ``maps`` method cell); ``dataset``
    (loaded) is needed for ``--pairs given``."""
    params = {"folder": str(Path(args.maps_dir).resolve()), "format": args.format,
              "index_base": args.index_base,
              "direction": "reverse" if args.reverse else "forward", "mat_key": args.mat_key}
    if args.spectra:
        params["spectra"] = str(Path(args.spectra).resolve())
    dataset_loaded = dataset
    dataset = {"name": args.dataset, "options": parse_params(args.option), "split": args.split,
               "train_split": args.split, "pairs": args.pairs}
    if args.data_root:
        dataset["root"] = args.data_root
    if args.n_pairs:
        dataset["n_pairs"] = args.n_pairs
    protocols = list(args.protocol or ["shapebench"])
    if args.pairs == "given":
        dataset["pair_list"] = given_pairs(Path(args.maps_dir), dataset_loaded)
        protocols = [p if p == "shapebench" or p.endswith(GIVEN_PAIRS) else f"{p}{GIVEN_PAIRS}"
                     for p in protocols]
    return {"name": "score", "seed": args.seed, "datasets": [dataset],
            "methods": [{"name": "maps", "params": params}], "metrics": ["geodesic_error"],
            "protocols": protocols, "max_queries": args.max_queries,
            "geodesic_method": args.geodesic_method, "report": False}


def _score(args: argparse.Namespace) -> int:
    from shapebench.run.runner import RunDirLocked, run_benchmark

    if not Path(args.maps_dir).is_dir():
        sys.stderr.write(f"shapebench score: {args.maps_dir}: no such folder\n")
        return 2
    try:
        loaded = None
        if args.pairs == "given":  # the files' pairs, read against the dataset's names
            from shapebench.datasets.registry import load_dataset

            loaded = load_dataset(args.dataset, root=args.data_root, **parse_params(args.option))
        config = config_from_dict(score_config(args, loaded), source="shapebench score")
        # --jobs: the runner builds the protocols' full distance matrices on that many
        # workers, into the cache, before the cell scores the maps
        results = run_benchmark(config, args.out, overwrite=True, progress=not args.quiet,
                                jobs=args.jobs)
    except (ConfigError, RunDirLocked) as exc:
        sys.stderr.write(f"shapebench score: {exc}\n")
        return 2
    lines = summary_lines(config, results, Path(args.maps_dir), Path(args.out))
    sys.stdout.write("".join(f"{line}\n" for line in lines))
    return 1 if len(results.errors) else 0


def _protocol_line(scores, protocol: str) -> str:
    rows = scores[(scores["metric"] == "mean_error") & (scores["protocol"] == protocol)]
    if protocol == "shapebench":
        rows = rows[rows["normalization"] == "sqrt_area"]
    counts = scores[(scores["metric"] == "pairs_scored") & (scores["protocol"] == protocol)]
    value = f"{100 * rows['value'].iloc[0]:.3f} x100" if len(rows) else "nothing scored"
    scored = ""
    if len(counts):
        done, total = int(counts["value"].iloc[0]), int(counts["n"].iloc[0])
        scored = f" ({done} of {total} pairs" + (f", {total - done} missing)" if done < total
                                                 else ")")
    return f"{protocol}: mean geodesic error {value}{scored}"


def reversed_files(errors, folder: Path, scored: set[tuple[str, str]]) -> list[tuple[str, str]]:
    """Pairs ``(S, T)`` that have no map while the file ``T-S`` is there and went unscored
    (no protocol asks for ``T -> S``): maps given in the other direction of the protocols'
    pairs."""
    import re

    from shapebench.evaluation.map_files import map_extensions, pair_stem

    stems = {p.stem for p in folder.iterdir() if p.suffix in map_extensions()}
    missing = set()
    for stage in errors["stage"] if len(errors) else []:
        found = re.match(r"pair (.+?)->(.+?): ", str(stage))
        if found:
            missing.add((found.group(1), found.group(2)))
    return sorted((s, t) for s, t in missing if pair_stem(t, s) in stems
                  and pair_stem(s, t) not in stems and (t, s) not in scored)


def summary_lines(config, results, folder: Path, out: Path) -> list[str]:
    """What ``score`` prints: at most :data:`MAX_LINES` lines whatever is missing."""
    scores = results.scores
    if "protocol" not in scores:
        scores = scores.assign(protocol="shapebench")
    scores = scores.assign(protocol=scores["protocol"].fillna("shapebench"))
    lines = [f"results in {out}"]
    lines += [_protocol_line(scores, p) for p in config.protocols]
    errors = results.errors
    if len(errors) == 0:
        return lines
    pairs = results.pairs
    scored = set(zip(pairs["source"], pairs["target"], strict=True)) if len(pairs) else set()
    flipped = reversed_files(errors, folder, scored)
    if flipped:
        s, t = flipped[0]
        lines.append(f"{len(flipped)} files hold pairs in the other direction of the protocols' "
                     f"(e.g. {t}-{s} for the pair {s}->{t}): write each map as "
                     "SOURCE-TARGET for the protocol's direction, or score the files' own pairs "
                     "with --pairs given (and --reverse if each file A-B maps B onto A)")
    kinds = errors["error_type"].value_counts()
    by_kind = ", ".join(f"{n} {kind}" for kind, n in kinds.items())
    lines.append(f"{len(errors)} problems ({by_kind}); the first {min(SHOWN_PROBLEMS, len(errors))}:")
    for row in errors.head(SHOWN_PROBLEMS).itertuples():
        text = f"{row.stage}: {row.error_type}: {row.message}"
        lines.append(f"  {text[:200]}{'...' if len(text) > 200 else ''}")
    lines.append(f"all of them: {out / 'errors.parquet'}")
    return lines[:MAX_LINES]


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
                        help="the shapebench protocol's pairs (dataset pair mode, default all); "
                             "'given': exactly the files' pairs, under every protocol (named "
                             "NAME@given: its geodesics and normalisation, not its pairs)")
    parser.add_argument("--n-pairs", type=int, help="shapebench protocol: at most this many pairs")
    parser.add_argument("--max-queries", type=int, default=1000,
                        help="shapebench/chen2018 protocols: farthest-point queries per pair")
    parser.add_argument("--geodesic-method", default="fmm",
                        help="shapebench/chen2018 protocols: the geodesic solver")
    parser.add_argument("--seed", type=int, default=0, help="draws the farthest-point queries")
    parser.add_argument("--jobs", type=int, default=available_cores(),
                        help="worker processes: the protocols' geodesic matrices the first time "
                             "(cached after), then the map files read in shards (default: the "
                             "available cores)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(func=_score)
