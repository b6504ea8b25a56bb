"""What one cell (or one fit) of the benchmark matrix does. Runs inside a worker.

Each public function here takes plain, picklable arguments (the configuration as a
dict, the cell as a dict, the run directory as a string), so it can run in this
process, a local worker process or on a Dask worker alike.

A cell never raises: a failure (a broken plugin, a bad mesh) becomes a row of the
``errors`` table and the cell is written with status ``"error"``; rows already computed
for earlier pairs are kept.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import logging
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shapebench.config import BenchmarkConfig, ComponentSpec, DatasetSpec, config_from_dict
from shapebench.datasets.base import global_template_correspondences
from shapebench.results import write_cell, write_json_atomic
from shapebench.runner import find_by_label

logger = logging.getLogger(__name__)

# -- loading ------------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _load_dataset_cached(spec_json: str):
    from shapebench.datasets.registry import load_dataset

    spec = json.loads(spec_json)
    return load_dataset(spec["name"], root=spec["root"], **spec["options"])


def load_dataset_spec(spec: DatasetSpec):
    """The :class:`~shapebench.datasets.base.Dataset` a spec names (cached per process)."""
    return _load_dataset_cached(json.dumps({"name": spec.name, "root": spec.root,
                                            "options": spec.options}, sort_keys=True))


def _model_dir(run_dir: Path, fit_id: str) -> Path:
    return run_dir / "models" / fit_id


def _accepts(fn, name: str) -> bool:
    params = inspect.signature(fn).parameters
    return name in params or any(p.kind == p.VAR_KEYWORD for p in params.values())


def _load_fitted(cls, params: dict, path: Path):
    """Load a saved learned descriptor, whether ``load`` is a classmethod or a method."""
    loader = inspect.getattr_static(cls, "load", None)
    if isinstance(loader, (classmethod, staticmethod)):
        return cls.load(path)
    instance = cls(**params)
    result = instance.load(path)
    return result if result is not None else instance


def load_fitted_model(cls, params: dict, folder: Path, info: dict):
    """The model a ``fit.json`` names, confined to its folder and checked against its hash.

    ``info["model_file"]`` must be a relative name inside ``folder`` (the fit's folder in
    the run directory); the loaded model's ``weights_hash()`` must equal the recorded
    ``info["weights_hash"]``, so a swapped or edited model file is refused.
    """
    from shapebench.paths import confined_path

    where = f"{folder / 'fit.json'}: model_file"
    path = confined_path(folder, info.get("model_file", "model"), where)
    model = _load_fitted(cls, params, path)
    recorded = info.get("weights_hash")
    if recorded is not None and model.weights_hash() != recorded:
        raise ValueError(f"{path}: the model's weights hash {model.weights_hash()} differs from "
                         f"the {recorded} recorded in {folder / 'fit.json'}; the model file was "
                         "replaced or edited (delete the folder to refit)")
    return model


def execute_fit(config_dict: dict, fit: dict, run_dir: str, overwrite: bool = False) -> dict:
    """Fit one learned descriptor on its training split and save it under ``models/``."""
    from shapebench.descriptors.registry import make_descriptor

    config = config_from_dict(config_dict)
    run_dir = Path(run_dir)
    folder = _model_dir(run_dir, fit["fit_id"])
    if (folder / "fit.json").is_file() and not overwrite:
        return json.loads((folder / "fit.json").read_text())
    dataset_spec = find_by_label(config.datasets, fit["dataset"])
    desc_spec = find_by_label(config.descriptors, fit["descriptor"])
    dataset = load_dataset_spec(dataset_spec)
    descriptor = make_descriptor(desc_spec.name, **desc_spec.params)
    train = dataset.split(dataset_spec.train_split)
    val = dataset.split(dataset_spec.val_split) if dataset.splits.get(dataset_spec.val_split) else []
    # one template space over all groups (classes), so mixed-class training is well defined
    corr = global_template_correspondences(train + val)
    kwargs: dict[str, Any] = {}
    if val and _accepts(descriptor.fit, "val_shapes"):
        kwargs["val_shapes"] = [r.shape for r in val]
        kwargs["val_correspondences"] = corr[len(train):]
    t0 = time.perf_counter()
    descriptor.fit([r.shape for r in train], corr[:len(train)], **kwargs)
    seconds = time.perf_counter() - t0
    folder.mkdir(parents=True, exist_ok=True)
    saved = descriptor.save(folder / "model")  # may add a suffix; returns what it wrote
    model_file = Path(saved).name if saved is not None else "model"
    info = {"fit_id": fit["fit_id"], "model_file": model_file, "dataset": fit["dataset"],
            "descriptor": fit["descriptor"],
            "seconds": seconds, "n_train": len(train), "weights_hash": descriptor.weights_hash(),
            "history": getattr(descriptor, "history_", None),
            "metadata": getattr(descriptor, "fit_metadata_", None)}
    write_json_atomic(folder / "fit.json", info)
    return info


def build_descriptor(config: BenchmarkConfig, dataset_spec: DatasetSpec, desc_spec: ComponentSpec,
                     run_dir: Path):
    """A ready-to-compute descriptor: built-in/hand-crafted, or loaded from ``models/``."""
    from shapebench.descriptors.registry import get_descriptor_class
    from shapebench.runner import plan_fits

    cls = get_descriptor_class(desc_spec.name)
    if not cls.info.learned:
        return cls(**desc_spec.params), None
    source = find_by_label(config.datasets, dataset_spec.fit_on) if dataset_spec.fit_on else dataset_spec
    for fit in plan_fits(config):
        if fit.dataset == source.label and fit.descriptor == desc_spec.label:
            folder = _model_dir(run_dir, fit.fit_id)
            if not (folder / "fit.json").is_file():
                execute_fit(config.to_dict(), {"dataset": fit.dataset, "descriptor": fit.descriptor,
                                               "fit_id": fit.fit_id}, str(run_dir))
            info = json.loads((folder / "fit.json").read_text())
            return load_fitted_model(cls, desc_spec.params, folder, info), info
    raise RuntimeError(f"no fit planned for {desc_spec.label} on {source.label}")


# -- timing -------------------------------------------------------------------------
@dataclass
class Timings:
    """Accumulates (stage, seconds, device) rows; CUDA events when a GPU is in use."""

    rows: list[dict] = field(default_factory=list)

    @contextlib.contextmanager
    def stage(self, name: str, cuda: bool = False) -> Iterator[None]:
        events = None
        if cuda:
            import torch

            events = (torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True))
            events[0].record()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            if events is not None:
                import torch

                events[1].record()
                torch.cuda.synchronize()
                self.rows.append({"stage": name, "seconds": events[0].elapsed_time(events[1]) / 1e3,
                                  "device": f"cuda:{torch.cuda.get_device_name(0)}"})
            self.rows.append({"stage": name, "seconds": time.perf_counter() - t0, "device": "cpu-wall"})


def _uses_cuda(descriptor) -> bool:
    device = getattr(descriptor, "device", None)
    if device is None or not isinstance(device, str):
        return False
    try:
        import torch
    except ImportError:
        return False
    return torch.cuda.is_available() and (device in ("auto", "cuda") or device.startswith("cuda:"))


# -- geodesics ------------------------------------------------------------------------
#: What replaces fast marching on a mesh it cannot handle (the pair's rows name it).
GEODESIC_FALLBACK = "heat"


def geodesic_rows(shape, sources: np.ndarray, method: str) -> tuple[np.ndarray, str]:
    """Geodesic distances ``(len(sources), n_vertices) float32`` from ``sources``, cached.

    Returns the distances and the solver that produced them: with ``method="fmm"`` on a
    mesh fast marching cannot handle, the :data:`GEODESIC_FALLBACK` method (with a
    warning), named ``"heat:... [fallback from fmm]"``.
    """
    from shapebench.geometry.cache import Cache
    from shapebench.geometry.geodesics import GeodesicSolver

    sources = np.asarray(sources, dtype=np.int64)

    def compute():
        result = GeodesicSolver(shape, method=method, fallback=GEODESIC_FALLBACK).distances(sources)
        return {"distances": result.distances.astype(np.float32),
                "solver": np.frombuffer(result.solver.encode(), dtype=np.uint8)}

    params = {"method": method, "sources": sources, "fallback": GEODESIC_FALLBACK}
    arrays = Cache.default().get_or_compute("geodesic_rows", shape.hash, params, 1, compute,
                                            required=("distances", "solver"))
    return arrays["distances"], bytes(arrays["solver"]).decode()


@functools.lru_cache(maxsize=64)
def _diameter(shape_hash: str, method: str, shape_ref: Any) -> float:
    from shapebench.geometry.geodesics import geodesic_diameter

    return float(geodesic_diameter(shape_ref.shape, method=method, fallback=GEODESIC_FALLBACK))


class _ShapeRef:
    """Hashable wrapper so a Shape can key an lru_cache by its content hash."""

    def __init__(self, shape) -> None:
        self.shape = shape

    def __hash__(self) -> int:
        return hash(self.shape.hash)

    def __eq__(self, other) -> bool:
        return isinstance(other, _ShapeRef) and other.shape.hash == self.shape.hash


def normalisers(shape, method: str) -> dict[str, float]:
    """Geodesic-error normalisers of a target shape: ``sqrt_area`` and ``geodesic_diameter``."""
    return {"sqrt_area": float(np.sqrt(shape.area)),
            "geodesic_diameter": _diameter(shape.hash, method, _ShapeRef(shape))}


def query_points(source_vertices: np.ndarray, shape, max_queries: int, seed: int) -> np.ndarray:
    """Indices into ``source_vertices``: a Euclidean farthest-point subset of at most ``max_queries``.

    The first point is drawn with ``seed``; the result is sorted.
    """
    from shapebench.matching.nn import farthest_point_sampling

    n = len(source_vertices)
    if n <= max_queries:
        return np.arange(n)
    first = int(np.random.default_rng(seed).integers(n))
    picked = farthest_point_sampling(shape.vertices[source_vertices], max_queries, first=first)
    return np.sort(picked)


# -- the cell -------------------------------------------------------------------------
def execute_cell(config_dict: dict, cell: dict, run_dir: str) -> dict:
    """Run one cell and write it to ``RUN_DIR/cells/<cell_id>``; never raises."""
    from shapebench import protocol as glue

    config = config_from_dict(config_dict)
    run_dir = Path(run_dir)
    dataset_spec = find_by_label(config.datasets, cell["dataset"])
    labels = {"dataset": cell["dataset"], "descriptor": cell["descriptor"], "matcher": cell["matcher"]}
    rows: dict[str, list[dict]] = {"scores": [], "curves": [], "pairs": [], "timings": [],
                                   "errors": []}
    timings = Timings()
    stage = "setup"
    status = "ok"
    extra: dict[str, Any] = {}
    context = None
    t_cell = time.perf_counter()
    try:
        stage = "dataset"
        dataset = load_dataset_spec(dataset_spec)
        pairs = dataset.pairs(split=dataset_spec.split, mode=dataset_spec.pairs,
                              n=dataset_spec.n_pairs, seed=config.seed)
        if not pairs:
            raise ValueError(f"dataset {dataset_spec.label}: no evaluation pairs in split "
                             f"{dataset_spec.split!r}")
        context = glue.CellContext(config=config, dataset=dataset, dataset_spec=dataset_spec,
                                   cell=cell, run_dir=run_dir, timings=timings, rows=rows,
                                   labels=labels)
        if cell["kind"] == "method":
            stage = "descriptor_fit"
            method_spec = find_by_label(config.methods, cell["matcher"])
            context.method = glue.fit_method(context, method_spec)
            context.descriptor_params = json.dumps(method_spec.params, sort_keys=True, default=str)
        else:
            stage = "descriptor_fit"
            desc_spec = find_by_label(config.descriptors, cell["descriptor"])
            context.descriptor, fit_info = build_descriptor(config, dataset_spec, desc_spec, run_dir)
            context.descriptor_params = json.dumps(desc_spec.params, sort_keys=True, default=str)
            context.cuda = _uses_cuda(context.descriptor)
            if fit_info:
                timings.rows.append({"stage": "descriptor_fit", "seconds": fit_info["seconds"],
                                     "device": "cpu-wall"})
                extra["fit"] = fit_info
            if cell["kind"] == "match":
                context.matcher = find_by_label(config.matchers, cell["matcher"])
        for source_name, target_name in pairs:
            stage = f"pair {source_name}->{target_name}"
            glue.evaluate_pair(context, dataset[source_name], dataset[target_name])
        stage = "aggregate"
        glue.aggregate(context)
        if context.metric_failures:
            status = "partial"  # the failed metrics are rows of errors; the rest is kept
    except Exception as exc:  # noqa: BLE001 - every failure becomes an error row
        status = "error"
        rows["errors"].append({"stage": stage, "error_type": type(exc).__name__,
                               "message": str(exc), "traceback": traceback.format_exc()})
        logger.error("cell %s failed at %s: %s", cell["cell_id"], stage, exc)
    timings.rows.append({"stage": "cell_total", "seconds": time.perf_counter() - t_cell,
                         "device": "cpu-wall"})
    rows["timings"] = timings.rows
    tables = {}
    for name, items in rows.items():
        frame = pd.DataFrame(items)
        if len(frame):
            for key, value in labels.items():
                frame.insert(0, key, value)
            frame.insert(0, "seed", config.seed)
            frame.insert(0, "cell_id", cell["cell_id"])
        tables[name] = frame
    info = {**cell, "status": status, "seed": config.seed, **extra}
    artifacts = context.artifacts if context is not None else {}
    write_cell(run_dir, cell["cell_id"], info, tables, artifacts)
    return info
