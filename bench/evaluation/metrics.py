"""Metrics by name: a :class:`Metric` accumulates over a cell's pairs and yields its rows.

The registry is a :class:`shapebench.core.plugins.PluginRegistry` (the descriptors' and
matchers' machinery): ad hoc registrations, the built-ins (:data:`BUILTINS`, in
:mod:`shapebench.evaluation.builtin_metrics`), then entry points of the group
``shapebench.metrics``::

    [project.entry-points."shapebench.metrics"]
    my_metric = "my_pkg.metrics:MyMetric"

A configuration's ``metrics = [...]`` names them; each runs in the cells of its
``info.cells`` kind. Its :attr:`MetricInfo.columns` tell the report which scores to show,
how to label and format them and which way is better.

Writing one::

    class Hit1(Metric):
        info = MetricInfo("hit1", cells="match", columns=(
            Column("hit1", "hit@1 cm", higher_is_better=True, unit="%"),))

        def __init__(self) -> None:
            self.hits_ = []

        def update(self, pair, correspondence):
            gt = pair.ground_truth[correspondence.rows, 1]
            self.hits_.append(correspondence.predicted == gt)
            return [{"metric": "hit1", "value": float(self.hits_[-1].mean())}]

        def compute(self):
            hits = np.concatenate(self.hits_)
            return {"scores": [{"metric": "hit1", "value": float(hits.mean()), "n": len(hits)}]}
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

from shapebench.core.plugins import Info, Parametrized, PluginRegistry, UnknownPluginError, builtin_targets
from shapebench.core.schema import Key

ENTRY_POINT_GROUP = "shapebench.metrics"

#: Built-in metrics: name -> "module:Class" (from ``builtins.toml``, imported on first use).
BUILTINS: dict[str, str] = builtin_targets("metric")

#: What a configuration computes when it names no ``metrics`` (built-ins all;
#: ``symmetry_flips``, an analysis, only when named).
DEFAULT_METRICS: tuple[str, ...] = ("cmc", "roc", "geodesic_error")

#: The kinds of cell a metric can run in: ``descriptor`` cells have descriptors only;
#: ``match`` cells (a matcher or an end-to-end method) have a correspondence.
CELL_KINDS = ("descriptor", "match")


class Column(NamedTuple):
    """One column of the report's summary tables.

    ``metric`` is the ``scores`` row's metric name, ``normalization`` the row's
    normalisation (``None``: any, e.g. descriptor metrics), ``unit`` the format: ``"%"``
    for fractions shown as percentages, ``""`` for plain numbers.
    """

    metric: str
    label: str
    higher_is_better: bool
    normalization: str | None = None
    unit: str = ""


class Curve(NamedTuple):
    """One figure of the report: the ``curves`` rows named ``curve`` (and ``normalization``).

    ``title``, ``xlabel``, ``ylabel`` and ``caption`` label it (``y`` is drawn in %);
    ``log_x`` draws x on a log axis, ``chance`` the diagonal ``y = x``; ``pair_points`` is
    the prefix of per-pair metrics that give the curve's value at ``x`` (``"cmc@"``:
    ``cmc@10`` is the curve at 10; ``correct@0.25/<normalization>``), drawn as bootstrap
    confidence bars.
    """

    curve: str
    title: str
    xlabel: str
    ylabel: str
    normalization: str | None = None
    caption: str = ""
    log_x: bool = False
    chance: bool = False
    pair_points: str = ""


@dataclass(frozen=True, kw_only=True)
class MetricInfo(Info):
    """What a metric is: the shared :class:`~shapebench.core.plugins.Info` (name, version,
    citation, summary, requires), the cells it runs in and its report columns.

    ``curves`` are the report's figures of its curve rows; ``pair_sort`` names the per-pair
    metric that orders the report's per-pair table (worst pair first) and whether higher
    is better.
    """

    cells: str  # one of CELL_KINDS
    columns: tuple[Column, ...] = ()
    curves: tuple[Curve, ...] = ()
    pair_sort: tuple[str, bool] | None = None

    def __post_init__(self) -> None:
        if self.cells not in CELL_KINDS:
            raise ValueError(f"metric {self.name!r}: cells must be one of {CELL_KINDS}, got "
                             f"{self.cells!r}")


class Metric(Parametrized):
    """Accumulates one metric over the pairs of a cell.

    ``__init__`` only stores parameters (scikit-learn's contract); keyword parameters
    come from the configuration's ``metric_params`` (only those the constructor takes).
    The protocol makes a fresh instance per cell and calls :meth:`update` for every pair,
    then :meth:`compute` once.
    """

    info: MetricInfo
    #: Types of the parameters a configuration's ``metric_params`` may set, checked when
    #: it loads (:class:`~shapebench.core.schema.Key` per constructor parameter; the shared
    #: :attr:`~shapebench.core.plugins.Parametrized.param_schema`).
    param_schema: dict[str, Key] = {}

    def update(self, pair, correspondence) -> list[dict[str, Any]]:
        """Accumulate one :class:`~shapebench.evaluation.pair.Pair`.

        ``correspondence`` is a :class:`~shapebench.evaluation.pair.PairCorrespondence` in match
        cells, ``None`` in descriptor cells. Returns the pair's own rows (``metric``,
        ``value``, optional ``geodesic_solver``) for ``pairs.parquet``.
        """
        raise NotImplementedError

    def warm(self, pair, correspondence) -> None:
        """Compute into the disk cache what :meth:`update` will read for this pair,
        without accumulating it (the cell calls :meth:`update` later, on its own
        instance). A map shard calls this on a throwaway instance, so that the per-pair
        work (geodesic rows, normalisers) runs on every worker rather than in the cell
        alone. The default calls :meth:`update`; a metric whose inputs are cached can do
        less, and need not read what the cache already holds.
        """
        self.update(pair, correspondence)

    def compute(self) -> dict[str, list[dict[str, Any]]]:
        """The cell's rows: ``{"scores": [...], "curves": [...]}``.

        A score row has ``metric``, ``value``, ``n`` and optionally ``normalization`` and
        ``geodesic_solver``; a curve row ``curve``, ``x``, ``y`` and optionally the same.
        """
        raise NotImplementedError


REGISTRY = PluginRegistry("metric", ENTRY_POINT_GROUP, BUILTINS, Metric)
UnknownMetricError = UnknownPluginError


def register_metric(name: str, target: str | type[Metric], *, overwrite: bool = False) -> None:
    """Register a metric class (or ``"module:Class"``) under ``name`` for this process."""
    REGISTRY.register(name, target, overwrite=overwrite)


def metric_names() -> list[str]:
    """Sorted names of every registered metric (nothing is imported)."""
    return REGISTRY.names()


def get_metric_class(name: str | type[Metric]) -> type[Metric]:
    """The class of a metric name or ``"module:Class"`` target (did-you-mean on unknown names)."""
    return REGISTRY.get_class(name)


def make_metric(name: str, params: dict[str, Any] | None = None) -> Metric:
    """A fresh metric with the ``params`` its constructor takes (others are left out).

    A key ``"<name>.<param>"`` is for this metric only (how a plugin metric's parameters
    are given in ``metric_params``); it wins over a plain ``<param>``.
    """
    cls = get_metric_class(name)
    wanted = set(cls._param_names())
    params = params or {}
    chosen = {k: v for k, v in params.items() if k in wanted}
    prefix = f"{name}."
    chosen.update({k[len(prefix):]: v for k, v in params.items()
                   if k.startswith(prefix) and k[len(prefix):] in wanted})
    return cls(**chosen)


def metric_param_schema(names: list[str]) -> dict[str, Key]:
    """The ``metric_params`` keys (and their types) the named metrics declare.

    A name that cannot be resolved is left out here: plan-time validation reports it
    with did-you-mean.
    """
    schema: dict[str, Key] = {}
    for name in names:
        try:
            schema.update(get_metric_class(name).param_schema)
        except Exception:  # noqa: BLE001 - reported by shapebench.run.plan.validate_config
            continue
    return schema


def metric_param_names(names: list[str]) -> set[str]:
    """Every ``metric_params`` key that one of the named metrics takes."""
    return {p for name in names for p in get_metric_class(name)._param_names()}


def metrics_of_kind(names: list[str], cells: str) -> list[str]:
    """The metrics among ``names`` that run in cells of kind ``cells`` (``descriptor``/``match``).

    Correspondence (``match``) cells always score their matches: when ``names`` holds no
    metric of that kind, the default ones of it (``geodesic_error``) run.
    """
    chosen = [name for name in names if get_metric_class(name).info.cells == cells]
    if not chosen and cells == "match":
        chosen = [name for name in DEFAULT_METRICS if get_metric_class(name).info.cells == cells]
    return chosen


#: Report columns of plugin metrics read from runs (``run.json``'s ``metric_columns``), by
#: cell kind: a metric given as ``path.py:Class`` is ranked by a later ``shapebench
#: report`` that never imported it.
_RUN_COLUMNS: dict[str, list[Column]] = {kind: [] for kind in CELL_KINDS}


def plugin_columns(names: list[str]) -> dict[str, list[list[Any]]]:
    """``cells -> columns`` (as lists) of the non-built-in metrics among ``names``, for
    ``run.json``."""
    out: dict[str, list[list[Any]]] = {}
    for name in names:
        if name in BUILTINS:
            continue
        info = get_metric_class(name).info
        out.setdefault(info.cells, []).extend(list(c) for c in info.columns)
    return out


def remember_columns(recorded: dict[str, list[list[Any]]] | None) -> None:
    """Make the columns a run recorded (:func:`plugin_columns`) known to :func:`report_columns`."""
    for cells, columns in (recorded or {}).items():
        for column in columns:
            col = Column(*column)
            if cells in _RUN_COLUMNS and col not in _RUN_COLUMNS[cells]:
                _RUN_COLUMNS[cells].append(col)


def report_columns(cells: str, names: list[str] | None = None) -> tuple[Column, ...]:
    """The report columns of the metrics of one cell kind, built-ins first.

    ``names`` limits them to those metrics; by default every registered metric that can
    be loaded (a broken plugin is left out rather than breaking the report), then those
    recorded by the runs read so far (:func:`remember_columns`).
    """
    columns: list[Column] = []
    for name in names if names is not None else list(BUILTINS) + [
            n for n in metric_names() if n not in BUILTINS]:
        try:
            info = get_metric_class(name).info
        except Exception:  # noqa: BLE001 - a broken plugin must not break the report
            continue
        if info.cells == cells:
            columns += [c for c in info.columns if c not in columns]
    if names is None:
        columns += [c for c in _RUN_COLUMNS.get(cells, []) if c not in columns]
    return tuple(columns)


def _report_infos(names: list[str] | None) -> list[MetricInfo]:
    infos = []
    for name in names if names is not None else list(BUILTINS) + [
            n for n in metric_names() if n not in BUILTINS]:
        try:
            infos.append(get_metric_class(name).info)
        except Exception:  # noqa: BLE001 - a broken plugin must not break the report
            continue
    return infos


def report_curves(names: list[str] | None = None) -> tuple[Curve, ...]:
    """The report's curve figures of the metrics (default every registered one), built-ins
    first, each once."""
    out: list[Curve] = []
    for info in _report_infos(names):
        out += [c for c in info.curves if c not in out]
    return tuple(out)


def report_pair_sorts(cells: str, names: list[str] | None = None) -> tuple[tuple[str, bool], ...]:
    """The per-pair sort keys ``(metric, higher is better)`` of the metrics of one cell
    kind, built-ins first: the report orders its per-pair table by the first one present."""
    return tuple(info.pair_sort for info in _report_infos(names)
                 if info.cells == cells and info.pair_sort is not None)

