"""The run's progress: one line for the whole run, with an estimate of the time left.

The estimate comes from two sources: the seconds that the same items took in earlier runs
(a small history kept in the cache directory, ``<cache>/timings/history.json``: cells by
cell id and, across versions, by the cell's kind and labels; fits by fit id; map shards by
their cell's labels and shard count), and the items finished so far in this run, which
scale the history to this machine's present speed (a loaded machine makes everything
slower alike). An item with no history counts as the mean of this run's finished items
of its own kind (a fit, a shard of pairs and a cell that only scores differ by orders of
magnitude); while no item of that kind has finished, the estimate leaves it out and says
so (``~2m10s+ left``), or says ``estimating`` when nothing is known. With ``jobs``
workers the remaining work is divided by ``jobs``.

On a terminal the line is rewritten in place (the components' own nested progress bars
are silenced for the run); with ``mode="cells"`` (``--quiet``, or output that is not a
terminal) each finished fit, shard and cell prints one line of its own.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

logger = logging.getLogger(__name__)

HISTORY_VERSION = 1
#: What the history holds, each ``{key: seconds}`` (a file without ``"shards"``, written
#: before shards were recorded, reads as having none).
HISTORY_KINDS = ("cells", "fits", "shards")


def history_path() -> Path | None:
    from shapebench.geometry.cache import default_cache_dir

    root = default_cache_dir()
    return None if root is None else root / "timings" / "history.json"


def load_history(path: Path | None = None) -> dict[str, dict[str, float]]:
    """``{"cells": {key: seconds}, "fits": {fit_id: seconds}, "shards": {key: seconds}}`` of
    earlier runs (empty if none)."""
    path = history_path() if path is None else path
    empty: dict[str, dict[str, float]] = {kind: {} for kind in HISTORY_KINDS}
    if path is None or not path.is_file():
        return empty
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return empty
    if not isinstance(data, dict) or data.get("version") != HISTORY_VERSION:
        return empty
    return {kind: {str(k): float(v) for k, v in (data.get(kind) or {}).items()
                   if isinstance(v, (int, float))} for kind in HISTORY_KINDS}


def save_history(history: dict[str, dict[str, float]], path: Path | None = None) -> None:
    """Merge ``history`` into the file (atomically; a failure only loses the estimate)."""
    path = history_path() if path is None else path
    if path is None:
        return
    try:
        merged = load_history(path)
        for kind in HISTORY_KINDS:
            merged[kind].update(history.get(kind, {}))
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"version": HISTORY_VERSION, **merged}, sort_keys=True))
        os.replace(tmp, path)
    except OSError as exc:
        logger.debug("could not save the timing history: %s", exc)


def label_key(cell: dict[str, Any]) -> str:
    """A cell's key across versions: its kind, dataset, descriptor and matcher labels."""
    return "|".join(str(cell.get(k, "")) for k in ("kind", "dataset", "descriptor", "matcher", "seed"))


def shard_key(cell: dict[str, Any], n_shards: int) -> str:
    """A map shard's key: its cell's labels and the number of shards its pairs were split in."""
    return f"{label_key(cell)}|shards={int(n_shards)}"


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


class RunProgress:
    """Progress of one run: fits, map shards, then cells; one line, or one line per
    finished item.

    Parameters
    ----------
    cells : list of dict
        The cells to run (planned cells as dicts: ``cell_id``, ``kind``, labels).
    n_reused : int
        Finished cells reused from an earlier run.
    fits : list of str
        The fit ids to run first.
    jobs : int
        Workers running at once (the remaining time is divided by it).
    mode : {"line", "cells", "off"}
    ready_fits : set of str
        Fits among ``fits`` already made (in the run directory or the cache): they are
        only copied, so they are left out of the estimate and of the history.
    """

    def __init__(self, cells: list[dict], n_reused: int, fits: list[str], jobs: int = 1,
                 mode: str = "line", stream: TextIO | None = None,
                 history: dict[str, dict[str, float]] | None = None,
                 ready_fits: set[str] | frozenset[str] = frozenset()) -> None:
        self.mode = mode
        self.stream = stream or sys.stderr
        self.jobs = max(1, int(jobs))
        given = load_history() if history is None else history
        self.history = {kind: dict(given.get(kind) or {}) for kind in HISTORY_KINDS}
        self.n_cells, self.n_reused = len(cells), n_reused
        self.n_fits = len(fits)
        self.cells_done = self.fits_done = self.failed = 0
        self.n_shards = self.shards_done = 0
        self.start = time.perf_counter()
        self.recorded: dict[str, dict[str, float]] = {kind: {} for kind in HISTORY_KINDS}
        # what is left, by kind: key -> the history's seconds (None: no history)
        self._left: dict[str, dict[Any, float | None]] = {
            "cells": {c["cell_id"]: self._cell_estimate(c) for c in cells},
            "fits": {f: self.history["fits"].get(f) for f in fits if f not in ready_fits},
            "shards": {}}
        self._ready_fits = set(ready_fits)
        self._done_estimated = 0.0  # history's seconds of the finished items that had one
        self._done_actual = 0.0  # their actual seconds
        self._actual: dict[str, list[float]] = {kind: [] for kind in HISTORY_KINDS}
        self._shard_seconds: dict[str, list[float]] = {}
        self._last_width = 0

    def _cell_estimate(self, cell: dict) -> float | None:
        cells = self.history["cells"]
        return cells.get(cell["cell_id"], cells.get(label_key(cell)))

    # -- events ---------------------------------------------------------------------------
    def fit_done(self, fit_id: str, seconds: float | None, ok: bool = True) -> None:
        self.fits_done += 1
        if fit_id in self._ready_fits:  # a copy: no measure of a fit, nor of this machine
            self._show(f"fit {fit_id} reused")
            return
        self._account("fits", self._left["fits"].pop(fit_id, None), seconds)
        if ok and seconds is not None:
            self.recorded["fits"][fit_id] = float(seconds)
        self._show(f"fit {fit_id} {'done' if ok else 'failed'}"
                   + (f" in {seconds:.1f} s" if seconds is not None else ""))

    def cell_done(self, cell: dict, status: str, seconds: float | None) -> None:
        self.cells_done += 1
        if status != "ok":
            self.failed += 1
        self._account("cells", self._left["cells"].pop(cell["cell_id"], None), seconds)
        if status == "ok" and seconds is not None:
            self.recorded["cells"][cell["cell_id"]] = float(seconds)
            self.recorded["cells"][label_key(cell)] = float(seconds)
        what = "/".join(str(cell.get(k)) for k in ("dataset", "descriptor", "matcher"))
        self._show(f"{cell.get('kind')} {what} {status}"
                   + (f" in {seconds:.1f} s" if seconds is not None else ""))

    def _account(self, kind: str, estimate: float | None, seconds: float | None) -> None:
        if seconds is None:
            return
        self._actual[kind].append(float(seconds))
        if estimate is not None:
            self._done_estimated += estimate
            self._done_actual += float(seconds)

    def add_shards(self, shards: list[tuple[dict, int, int]]) -> None:
        """Shards of cells' pairs (matched before the cells) that are to run: ``(cell,
        shard index, number of shards of that cell)`` each."""
        self.n_shards += len(shards)
        for cell, shard, n_shards in shards:
            self._left["shards"][(cell["cell_id"], int(shard))] = \
                self.history["shards"].get(shard_key(cell, n_shards))

    def shard_done(self, cell: dict, shard: int, n_shards: int, seconds: float | None,
                   ok: bool = True) -> None:
        self.shards_done += 1
        self._account("shards", self._left["shards"].pop((cell["cell_id"], int(shard)), None),
                      seconds)
        if ok and seconds is not None:  # the history keeps the mean of the cell's shards
            key = shard_key(cell, n_shards)
            self._shard_seconds.setdefault(key, []).append(float(seconds))
            self.recorded["shards"][key] = (sum(self._shard_seconds[key])
                                            / len(self._shard_seconds[key]))
        what = "/".join(str(cell.get(k)) for k in ("dataset", "descriptor", "matcher"))
        self._show(f"maps {what} shard {shard + 1}/{n_shards} {'done' if ok else 'failed'}"
                   + (f" in {seconds:.1f} s" if seconds is not None else ""))

    # -- the estimate ---------------------------------------------------------------------
    def estimate(self) -> tuple[float | None, bool]:
        """``(seconds left, complete)``: the history's estimates of what is left, scaled by
        this run's actual/estimated ratio so far, plus, for items without history, this
        run's mean of finished items of the same kind. ``complete`` is false when some
        items without history have no finished item of their kind to go by (they are left
        out); the seconds are ``None`` when nothing at all is known yet."""
        ratio = self._done_actual / self._done_estimated if self._done_estimated > 0 else 1.0
        total, complete, known_any = 0.0, True, False
        for kind, left in self._left.items():
            done = self._actual[kind]
            mean = sum(done) / len(done) if done else None
            for estimate in left.values():
                if estimate is not None:
                    total += estimate * ratio
                    known_any = True
                elif mean is not None:
                    total += mean
                    known_any = True
                else:
                    complete = False
        if not complete and not known_any:
            return None, False
        return total / self.jobs, complete

    def remaining_seconds(self) -> float | None:
        """Seconds left (:meth:`estimate`), ``None`` when nothing is known yet."""
        return self.estimate()[0]

    def line(self) -> str:
        elapsed = time.perf_counter() - self.start
        parts = []
        if self.n_fits:
            parts.append(f"fits {self.fits_done}/{self.n_fits}")
        if self.n_shards:
            parts.append(f"map shards {self.shards_done}/{self.n_shards}")
        cells = f"cells {self.cells_done}/{self.n_cells}"
        if self.n_reused:
            cells += f" (+{self.n_reused} reused)"
        parts.append(cells)
        if self.failed:
            parts.append(f"{self.failed} failed")
        parts.append(f"{_clock(elapsed)} elapsed")
        left, complete = self.estimate()
        parts.append("estimating" if left is None
                     else f"~{_clock(left)}{'' if complete else '+'} left")
        return "run: " + ", ".join(parts)

    def _show(self, event: str) -> None:
        if self.mode == "off":
            return
        if self.mode == "cells":
            self.stream.write(f"{self.line()} | {event}\n")
        else:
            text = self.line()
            self.stream.write("\r" + text + " " * max(0, self._last_width - len(text)))
            self._last_width = len(text)
        self.stream.flush()

    def begin(self) -> None:
        if self.mode == "line":
            self._show("")

    def close(self) -> None:
        """Finish the line and save this run's timings for the next run's estimate."""
        if self.mode == "line":
            self.stream.write("\n")
            self.stream.flush()
        if any(self.recorded.values()):
            save_history(self.recorded)


def progress_mode(progress: bool | str, stream: TextIO | None = None) -> str:
    """``"line"`` on a terminal, ``"cells"`` elsewhere (or when asked), ``"off"`` for False."""
    if progress is False or progress == "off":
        return "off"
    if progress == "cells":
        return "cells"
    stream = stream or sys.stderr
    return "line" if getattr(stream, "isatty", lambda: False)() else "cells"


@contextlib.contextmanager
def silenced_bars(active: bool) -> Iterator[None]:
    """Silence every tqdm bar for a block (the components' nested bars), in this process
    and in the worker processes it starts (``TQDM_DISABLE``)."""
    if not active:
        yield
        return
    from tqdm import std

    original = std.tqdm.__init__

    def quiet_init(self, *args, **kwargs):
        kwargs["disable"] = True
        original(self, *args, **kwargs)

    saved = os.environ.get("TQDM_DISABLE")
    os.environ["TQDM_DISABLE"] = "1"
    std.tqdm.__init__ = quiet_init
    try:
        yield
    finally:
        std.tqdm.__init__ = original
        if saved is None:
            os.environ.pop("TQDM_DISABLE", None)
        else:
            os.environ["TQDM_DISABLE"] = saved
