"""The one evaluation path of match and method cells: match every pair once, then score.

Every match or method cell (``shapebench run``, and ``shapebench score``, whose cells are
runs of the ``maps`` method on an outside codebase's files) has two stages:

1. **match** (:func:`pair_map`): the union of the pairs its protocols score
   (``shapebench``: the dataset entry's pairs; the others: their pair rule on the entry's
   ``split``, :func:`protocol_pairs`), each ``(source, target)`` once, in order, each
   matched once into a point map ``(n_source,) int64`` (``-1`` unmatched). Which source
   vertices are asked for (:func:`dense_maps`): with named protocols or ``export_maps``,
   every ground-truth point of the source (a method: every vertex); with the default
   protocol alone, the pair's farthest-point queries, which are all its metrics read
   (so a sparse matcher such as ``spectral`` sees the query set it always has). Maps are
   written to ``RUN_DIR/maps/<map id>/SOURCE-TARGET.npy`` with ``export_maps`` or when
   shards match a cell's pairs on several workers (:func:`maps_dir`; a ``/`` of a shape
   name written ``__``: :func:`shapebench.evaluation.map_files.pair_stem`); a later run of the same
   cell under other protocols, or a killed run resumed, reuses them;
2. **score** (:func:`evaluate_cell`): the maps of the entry's own pairs go to the
   configured metrics at the pair's farthest-point queries (protocol ``shapebench``),
   and the maps are scored under every other protocol with
   :func:`shapebench.evaluation.map_scoring.score_maps`.

A pair that fails to match (a missing or malformed map file, a matcher error) is an
``errors`` row naming it (status ``partial``); the other pairs are matched and scored,
and every protocol, the default included, counts the pairs it scored and lacks
(``pairs_scored``, ``pairs_missing`` scores). Rows of cells with named protocols carry
``protocol``.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.evaluation import cell as cell_protocol
from shapebench.evaluation.map_files import MapFileError, check_npy_rows, pair_stem
from shapebench.evaluation.map_scoring import ScoringOptions, protocol_pairs, score_maps, score_rows
from shapebench.evaluation.pair import Pair
from shapebench.evaluation.protocols import get_protocol
from shapebench.evaluation.seeds import pair_seed

logger = logging.getLogger(__name__)

DEFAULT_PROTOCOLS = ("shapebench",)


def dense_maps(config) -> bool:
    """Whether the match stage maps every ground-truth point (named protocols, or
    ``export_maps``: maps that any protocol can score later) rather than only the
    farthest-point queries of the default protocol's metrics."""
    return tuple(config.protocols) != DEFAULT_PROTOCOLS or bool(config.export_maps)


def protocol_facts(config, dataset_spec) -> dict[str, Any]:
    """What enters the ids of match and method cells: ``{}`` for the default (ids as
    before), else every protocol's facts, ``export_maps`` and a content hash of the
    shapes and ground truth the protocols' pairs read."""
    if tuple(config.protocols) == DEFAULT_PROTOCOLS and not config.export_maps:
        return {}
    from shapebench.evaluation.pair import load_dataset_spec

    dataset = load_dataset_spec(dataset_spec)
    options = ScoringOptions(config_pairs=[], split=dataset_spec.split)
    names: set[str] = set()
    for name in config.protocols:
        p = get_protocol(name)
        if p.pairs != "config":
            names.update(n for pair in protocol_pairs(p, dataset, options) for n in pair)
    digest = hashlib.sha1()
    for name in sorted(names):  # the shapes and ground truth the protocols' pairs read
        record = dataset[name]
        digest.update(f"{name}\0{record.shape.hash}\0{record.template}\0".encode())
        digest.update(np.ascontiguousarray(record.template_to_vertex, np.int64).tobytes())
    return {"protocols": [get_protocol(n).to_dict() for n in config.protocols],
            "protocol_data": digest.hexdigest()[:16], "export_maps": bool(config.export_maps)}


#: Cell-id facts that do not change a cell's maps (only how they are scored or kept).
_SCORING_FACTS = ("protocols", "protocol_data", "export_maps")


def maps_dir(run_dir: Path, cell_id: str, provenance: dict, seeded: bool = True) -> Path:
    """``RUN_DIR/maps/<map id>``: the exported maps of a cell (its id and ``provenance``).

    The map id is the cell id with its digest taken over the cell's facts *without* the
    protocols (:data:`_SCORING_FACTS`): cells that differ only in their protocols share a
    folder, so a run under other protocols reuses the maps already there (a map file is
    reused when it holds one target vertex per source vertex; an unreadable one is
    recomputed). A cell whose maps cannot depend on its replicate seed (``seeded`` false:
    :attr:`~shapebench.run.tasks.CellSpec.maps_seeded`) is filed under the configuration's
    ``seed`` (its ``pair_seed``) instead, so the replicates of WKS + ZoomOut match each
    pair once and share the folder of the configuration's own seed.
    """
    import json

    provenance = provenance or {}
    facts = {k: v for k, v in provenance.items() if k not in _SCORING_FACTS}
    if not seeded and "pair_seed" in facts:
        facts["seed"] = facts["pair_seed"]
    if "protocols" not in provenance:  # the default protocol's maps: queries only
        facts["queries"] = "farthest-point"
    digest = hashlib.sha1(json.dumps(facts, sort_keys=True, default=str).encode()).hexdigest()
    prefix = cell_id.rsplit("__", 1)[0]
    return Path(run_dir) / "maps" / f"{prefix}__{digest[:10]}"


def _load_map(folder: Path, source: str, target: str, n_source: int) -> np.ndarray | None:
    path = folder / f"{pair_stem(source, target)}.npy"
    if not path.is_file():
        return None
    try:
        check_npy_rows(path, n_source)  # from the header: a wrong file is never loaded
        point_map = np.load(path, allow_pickle=False)
    except MapFileError as exc:
        logger.warning("%s: matching the pair again", exc)
        return None
    except (OSError, ValueError) as exc:
        logger.warning("%s is unreadable (%s): matching the pair again", path, exc)
        return None
    if point_map.shape != (n_source,) or not np.issubdtype(point_map.dtype, np.integer):
        logger.warning("%s does not hold %d vertex indices: matching the pair again", path,
                       n_source)
        return None
    return point_map.astype(np.int64)


def _save_map(folder: Path, source: str, target: str, point_map: np.ndarray) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npy", dir=folder)
    try:
        with os.fdopen(fd, "wb") as handle:
            np.save(handle, point_map.astype(np.int64))
        os.replace(tmp, folder / f"{pair_stem(source, target)}.npy")
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _tag(rows: list[dict], name: str) -> None:
    for row in rows:
        row.setdefault("protocol", name)


#: A cell is split into shards of at least this many pairs (:func:`n_shards`).
MIN_PAIRS_PER_SHARD = 8


def entry_pairs(config, dataset, dataset_spec) -> list[tuple[str, str]]:
    """The dataset entry's own evaluation pairs (the same in every replicate)."""
    return dataset_spec.evaluation_pairs(dataset, pair_seed(config))


def n_shards(config, kind: str, dataset_spec, workers: int) -> int:
    """How many shards a cell's pairs are matched in before it runs: ``min(workers,
    pairs // MIN_PAIRS_PER_SHARD)`` for a cell that runs through this module (its maps
    are files), else 1 (a default cell, or a single worker).
    """
    if workers <= 1 or kind == "descriptor":
        return 1
    from shapebench.evaluation.pair import load_dataset_spec

    dataset = load_dataset_spec(dataset_spec)
    union, _ = cell_pairs(config, dataset, dataset_spec, entry_pairs(config, dataset, dataset_spec))
    return max(1, min(workers, len(union) // MIN_PAIRS_PER_SHARD))


def cell_pairs(config, dataset, dataset_spec, config_pairs: list[tuple[str, str]]
               ) -> tuple[list[tuple[str, str]], dict[str, list[tuple[str, str]]]]:
    """The pairs a cell matches: the union of its protocols' pairs, each once, in order.

    Returns
    -------
    union : list of (source, target)
        The entry's own pairs (``config_pairs``, when ``shapebench`` is one of the
        protocols) first, then every other protocol's (:func:`protocol_pairs`).
    scored : dict
        ``protocol name -> its pairs`` for every protocol but ``shapebench``.
    """
    options = ScoringOptions(config_pairs=config_pairs, split=dataset_spec.split)
    own = "shapebench" in config.protocols
    scored = {name: protocol_pairs(get_protocol(name), dataset, options)
              for name in config.protocols if name != "shapebench"}
    union = list(dict.fromkeys([*(config_pairs if own else []),
                                *(pair for pairs in scored.values() for pair in pairs)]))
    return union, scored


def shard_pairs(pairs: list[tuple[str, str]], shard: int, n_shards: int) -> list[tuple[str, str]]:
    """The pairs of shard ``shard`` of ``n_shards``: every ``n_shards``-th pair from
    ``shard`` on (pairs of one source spread over the shards alike)."""
    if not 0 <= shard < n_shards:
        raise ValueError(f"shard {shard} is not one of 0..{n_shards - 1}")
    return pairs[shard::n_shards]


def pair_map(state, dataset, source: str, target: str, folder: Path | None,
             overwrite: bool = False) -> tuple[np.ndarray, bool]:
    """The cell's point map of one pair, ``(n_source,) int64`` (``-1`` unmatched), and
    whether it was read from ``folder`` (``None``: neither read nor written).

    A map file in ``folder`` is reused unless ``overwrite`` (or it is unreadable, or of
    the wrong length); a computed map is written there. Matching errors propagate.
    """
    a, b = dataset[source], dataset[target]
    seed = state.config.seed if state.query_seed is None else state.query_seed
    if folder is not None and not overwrite:
        point_map = _load_map(folder, source, target, a.shape.n_vertices)
        if point_map is not None:
            return point_map, True
    link = dataset.link(source, target) if a.template != b.template else None  # DT4D-H inter
    # dense: every ground-truth point is scored (no sampling); else the default protocol
    # alone, whose metrics read the pair's farthest-point queries only
    dense = dense_maps(state.config)
    pair = Pair(a, b, state.geodesic_method, state.timings,
                max_queries=2**62 if dense else state.config.max_queries, seed=seed,
                descriptor=state.descriptor, cuda=state.cuda, link=link)
    if not dense:
        queries = pair.ground_truth[pair.queries, 0]
    else:
        queries = (np.arange(a.shape.n_vertices) if state.kind == "method"
                   else pair.ground_truth[:, 0])
    point_map = cell_protocol.pair_point_map(state, pair, queries)
    if folder is not None:
        _save_map(folder, source, target, point_map)
    return point_map, False


def match_shard(state, dataset, pairs: list[tuple[str, str]], folder: Path,
                overwrite: bool = False, warm: set[tuple[str, str]] | frozenset = frozenset()
                ) -> dict[str, Any]:
    """Match ``pairs`` (one shard of a cell's, :func:`shard_pairs`) into ``folder``.

    For the pairs in ``warm`` (the entry's own pairs, which the cell scores with its
    metrics) the metrics warm here, on ``state``'s throwaway instances
    (:func:`~shapebench.evaluation.cell.warm_pair`), so that what they compute and cache
    on disk (the geodesic rows at the pair's queries, the normalisers) is computed in the
    shards side by side, not by the cell alone, and what the cache already holds is not
    read twice; skipped when the disk cache is off. A pair that fails is logged and left without a file: the
    cell matches it again itself and records the error. Returns ``{"matched", "reused",
    "failed", "warmed"}`` counts.
    """
    from shapebench.geometry.cache import default_cache_dir

    warm = warm if default_cache_dir() is not None else frozenset()
    counts = {"matched": 0, "reused": 0, "failed": 0, "warmed": 0}
    for s, t in pairs:
        try:
            point_map, reused = pair_map(state, dataset, s, t, folder, overwrite)
        except Exception as exc:  # noqa: BLE001 - the cell records it when it meets the pair
            counts["failed"] += 1
            logger.warning("%s: matching %s->%s failed in a shard (%s)", state.label, s, t, exc)
            continue
        counts["reused" if reused else "matched"] += 1
        if (s, t) in warm:  # a metric failure here is the cell's to record
            with contextlib.suppress(Exception):
                cell_protocol.warm_pair(state, dataset[s], dataset[t], point_map)
                counts["warmed"] += 1
    return counts


def evaluate_cell(state, dataset, config_pairs: list[tuple[str, str]], maps_dir: Path,
                  keep_maps: bool | None = None) -> None:
    """Match the union of the protocols' pairs once each, score them, aggregate.

    Accumulates into ``state`` (a :class:`shapebench.evaluation.cell.CellState`) what
    :func:`shapebench.evaluation.cell.evaluate_pair` and :func:`~shapebench.evaluation.cell.aggregate`
    would, plus the rows of every other protocol (see the module docstring). Maps are
    read from and written to ``maps_dir`` when ``keep_maps`` (default: the
    configuration's ``export_maps``; a sharded cell reads what its shards wrote).
    """
    config = state.config
    protocols = [get_protocol(name) for name in config.protocols]
    seed = config.seed if state.query_seed is None else state.query_seed
    options = ScoringOptions(config_pairs=config_pairs, geodesic_method=state.geodesic_method,
                             max_queries=config.max_queries, seed=seed,
                             split=state.dataset_spec.split)
    union, scored = cell_pairs(config, dataset, state.dataset_spec, config_pairs)
    config_set = set(config_pairs) if "shapebench" in config.protocols else set()
    keep = config.export_maps if keep_maps is None else keep_maps
    folder = maps_dir if keep else None
    maps: dict[tuple[str, str], np.ndarray] = {}
    logger.info("cell %s: %d pairs for protocols %s", state.label, len(union), config.protocols)
    fitted = {id(m): m for m in (state.method or {}).values()}.values()
    for problem in (p for m in fitted if hasattr(m, "audit") for p in m.audit(dataset)):
        state.metric_failures += 1  # e.g. a map file that names no pair of the dataset
        state.rows["errors"].append({"stage": f"maps folder: {problem['file']}",
                                     "error_type": "MapFileError", "message": problem["message"],
                                     "traceback": ""})
    reused, failed, scored_own = 0, [], 0
    for i, (s, t) in enumerate(union):
        try:
            point_map, was_reused = pair_map(state, dataset, s, t, folder)
            reused += was_reused
        except Exception as exc:  # noqa: BLE001 - recorded; the other pairs go on
            state.metric_failures += 1
            state.rows["errors"].append({"stage": f"pair {s}->{t}: matching",
                                         "error_type": type(exc).__name__, "message": str(exc),
                                         "traceback": traceback.format_exc()})
            logger.debug("%s: matching %s->%s failed (%s)", state.label, s, t, exc)
            failed.append((s, t, exc))
            continue
        maps[(s, t)] = point_map
        if (s, t) in config_set:
            cell_protocol.evaluate_pair(state, dataset[s], dataset[t], point_map=point_map)
            scored_own += 1
        if (i + 1) % 50 == 0:
            logger.info("cell %s: %d of %d pairs matched", state.label, i + 1, len(union))
    if failed:  # one line, not one per pair: the errors table has them all
        s, t, exc = failed[0]
        logger.warning("%s: %d of %d pairs could not be matched (first: %s->%s: %s); they are "
                       "rows of the errors table", state.label, len(failed), len(union), s, t,
                       exc)
    if reused:
        logger.info("cell %s: %d of %d maps reused from %s", state.label, reused, len(union),
                    maps_dir)
    cell_protocol.aggregate(state)
    if config_set:
        n_own = len(config_set)
        state.rows["scores"] += [
            {"metric": "pairs_scored", "value": float(scored_own), "n": n_own,
             "normalization": "", "geodesic_solver": ""},
            {"metric": "pairs_missing", "value": float(n_own - scored_own), "n": n_own,
             "normalization": "", "geodesic_solver": ""}]
    if dense_maps(config):
        for table in ("scores", "curves", "pairs"):
            _tag(state.rows[table], "shapebench")
    for p in protocols:
        if p.name == "shapebench":
            continue
        with state.timings.stage(f"protocol:{p.name}"):
            result = score_maps(p, dataset, maps, options, pairs=scored[p.name])
        rows = score_rows(result)
        for table, items in rows.items():
            state.rows[table].extend(items)
        state.metric_failures += len(result.problems)
        logger.info("cell %s: protocol %s: %.5f over %d of %d pairs", state.label, p.name,
                    result.value, len(result.errors), len(result.pairs))

