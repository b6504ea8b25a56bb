"""When a training has converged: its validation metric stopped moving.

The rule (:func:`plateaued`), applied at every validation of a fit whose budget is
``stop = "converged"``: at step ``s``, compare the best value of the metric up to step
``(1 - window) * s`` with the best value up to ``s``. The training has stopped moving
when the best got better by less than ``tol`` (relative) over the last ``window`` of its
steps, with at least ``min_rows`` validations inside that window (so that one noisy row
neither stops a run nor keeps it going).

A plateau first lowers the learning rate (``lr_decays`` times, by ``decay_factor``:
the classic step schedule driven by the validation curve); the window of the next test
then starts after the decay. The plateau after the last decay stops the run
(``stopped_by = "converged"``). A run that reaches its step or wall-clock limit first is
reported as not converged (``converged = False`` in its record).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Convergence:
    """The stopping rule of a ``stop = "converged"`` fit.

    Attributes
    ----------
    metric : str
        History field tested (for example ``"val_geo_error"``).
    lower_is_better : bool
    window : float
        Fraction of the steps done that the test looks back over (0.2: the last 20 %).
    tol : float
        Relative improvement of the best value under which the curve has stopped moving.
    min_rows : int
        Validations needed inside the window before the test can succeed.
    lr_decays : int
        Plateaus that lower the learning rate before a plateau stops the run.
    decay_factor : float
        What each of those plateaus multiplies the learning rate by.
    """

    metric: str = "val_geo_error"
    lower_is_better: bool = True
    window: float = 0.2
    tol: float = 0.005
    min_rows: int = 3
    lr_decays: int = 2
    decay_factor: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 < self.window < 1.0:
            raise ValueError(f"the convergence window must be in (0, 1), got {self.window}")
        if self.tol < 0 or self.min_rows < 1 or self.lr_decays < 0:
            raise ValueError("tol must be >= 0, min_rows >= 1 and lr_decays >= 0")
        if not 0.0 < self.decay_factor < 1.0:
            raise ValueError(f"decay_factor must be in (0, 1), got {self.decay_factor}")


def relative_change(steps: Sequence[int], values: Sequence[float], window: float,
                    lower_is_better: bool = True) -> float | None:
    """Relative improvement of the running best over the last ``window`` of the steps.

    Parameters
    ----------
    steps : (n,) int
        Steps of the validation rows, increasing.
    values : (n,) float
        The metric at those rows (non-finite values never count as a best).
    window : float
        Fraction of the last step looked back over.

    Returns
    -------
    float or None
        ``(best before the window - best now) / |best before the window|`` (the sign
        flipped when higher is better), so ``>= 0``; None when no finite row lies before
        the window.
    """
    steps_a = np.asarray(steps, dtype=np.float64)
    vals = np.asarray(values, dtype=np.float64)
    if steps_a.size == 0:
        return None
    if not lower_is_better:
        vals = -vals
    vals = np.where(np.isfinite(vals), vals, np.inf)
    start = (1.0 - window) * steps_a[-1]
    before = vals[steps_a <= start]
    if before.size == 0 or not np.isfinite(before.min()):
        return None
    ref, now = before.min(), vals.min()
    return float((ref - now) / max(abs(ref), 1e-12))


def plateaued(steps: Sequence[int], values: Sequence[float], rule: Convergence,
              since_step: int = 0) -> bool:
    """Whether the curve has stopped moving at its last row (see the module docstring).

    Parameters
    ----------
    steps, values : the validation rows so far (steps increasing).
    rule : Convergence
    since_step : int
        The step of the last learning-rate decay: the window must start at or after it.
    """
    if len(steps) == 0:
        return False
    last = float(steps[-1])
    start = (1.0 - rule.window) * last
    if start < since_step:
        return False
    inside = sum(1 for s in steps if s > start)
    if inside < rule.min_rows:
        return False
    change = relative_change(steps, values, rule.window, rule.lower_is_better)
    return change is not None and change < rule.tol
