"""Uncertainty of the report's numbers: bootstrap confidence intervals over pairs.

A cell's headline score is the mean of its per-pair values (``pairs.parquet``), so its
uncertainty is that of a mean over the evaluated pairs: a percentile bootstrap
(:func:`scipy.stats.bootstrap`, 95 %, :data:`N_RESAMPLES` resamples, seeded by
:data:`SEED`) of the pair values. With fewer than two pairs there is no interval.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

CONFIDENCE = 0.95
N_RESAMPLES = 2000
SEED = 0
METHOD = "percentile"
CI_NOTE = (f"{100 * CONFIDENCE:g}% confidence intervals in brackets: {METHOD} bootstrap over the "
           f"evaluated pairs (scipy.stats.bootstrap, {N_RESAMPLES} resamples, seed {SEED}); "
           "'–' where the run stored no per-pair value of that metric or had a single pair.")


def bootstrap_ci(values: np.ndarray, seed: int = SEED, n_resamples: int = N_RESAMPLES,
                 confidence: float = CONFIDENCE) -> tuple[float, float]:
    """95 % bootstrap confidence interval of the mean of ``values`` ``(n,)``.

    Returns ``(nan, nan)`` for fewer than two finite values and ``(v, v)`` when all
    values are equal (the bootstrap distribution is a point).
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return float("nan"), float("nan")
    if np.ptp(v) == 0:
        return float(v[0]), float(v[0])
    res = stats.bootstrap((v,), np.mean, n_resamples=n_resamples, confidence_level=confidence,
                          method=METHOD, vectorized=True, rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def pair_metric(metric: str, normalization: str | None) -> str:
    """The ``pairs.parquet`` metric name of a score (``"mean_error/geodesic_diameter"``)."""
    return f"{metric}/{normalization}" if normalization else metric


def pair_cis(pairs: pd.DataFrame, metrics: dict[str, str], series_of,
             seed: int = SEED) -> dict[tuple[str, str], tuple[float, float, int]]:
    """``(series, label) -> (low, high, n_pairs)`` for every series with pair values.

    Parameters
    ----------
    pairs : rows of ``pairs.parquet`` (one dataset), with a ``run`` column
    metrics : table label -> pair metric name (see :func:`pair_metric`)
    series_of : function of a row giving its series name
    """
    out: dict[tuple[str, str], tuple[float, float, int]] = {}
    if pairs.empty:
        return out
    by_metric = {m: label for label, m in metrics.items()}
    sub = pairs[pairs["metric"].isin(by_metric)]
    if sub.empty:
        return out
    sub = sub.assign(series=sub.apply(series_of, axis=1))
    for (series, metric), group in sub.groupby(["series", "metric"]):
        values = group["value"].to_numpy(np.float64)
        low, high = bootstrap_ci(values, seed=seed)
        out[(series, by_metric[metric])] = (low, high, int(np.isfinite(values).sum()))
    return out


def seed_spread(values_by_seed: dict) -> tuple[float, float, int]:
    """``(mean, std, n_seeds)`` of per-seed values (std with ``ddof=1``, 0 for one seed)."""
    v = np.array([float(np.mean(x)) for x in values_by_seed.values()], dtype=np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, len(v)
