"""On-disk cache of derived data, keyed by content hash + function + parameters + version.

Entries are ``.npz`` archives of named arrays (plus a small JSON blob of metadata).
Writes are atomic (write to a temporary file in the same folder, then ``os.replace``),
so a killed process never leaves a half-written entry under the final name. An entry
that cannot be read (truncated, corrupt, missing arrays) is logged, deleted and
recomputed. An entry whose arrays do not have the shape and dtype the caller asked for
(``required`` given as a mapping of :data:`ArraySpec`) is a miss, recomputed and
overwritten: a planted or stale entry never reaches the caller.

Each process also keeps the entries it has read, up to ``MEMORY_ENTRY_MAX_BYTES`` each
and ``MEMORY_MAX_BYTES`` in all (least recently used first out), keyed by path and the
file's modification time and size, and hands out copies: a cell reads a shape's spectrum
and descriptors once per pair, and each shape is in many pairs.

Location: ``$SHAPEBENCH_CACHE`` if set, else the user cache directory from
platformdirs (``~/.cache/shapebench`` on Linux). ``SHAPEBENCH_CACHE=off`` disables it.

Example
-------
>>> cache = Cache("/tmp/sb-cache")                          # doctest: +SKIP
>>> arrays = cache.get_or_compute(
...     "spectrum", shape.hash, {"k": 200}, version=1,
...     compute=lambda: {"evals": evals, "evecs": evecs})  # doctest: +SKIP
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import os
import tempfile
import threading
import time
import zipfile
from collections import OrderedDict
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.core.paths import follow_umask
from shapebench.geometry.jsonable import jsonable

logger = logging.getLogger(__name__)

_META_KEY = "__meta_json__"

#: The per-process memory of read entries (module notes): larger entries are read each
#: time (a 100K-vertex spectrum should not stay in a process's memory for its sake).
MEMORY_ENTRY_MAX_BYTES = 32 << 20
MEMORY_MAX_BYTES = 384 << 20
_MEMORY: OrderedDict[Path, tuple[tuple[int, int], dict[str, np.ndarray], dict, int]] = OrderedDict()
_MEMORY_LOCK = threading.Lock()


def _remember(path: Path, signature: tuple[int, int], arrays: dict[str, np.ndarray],
              meta: dict) -> None:
    """Keep copies of an entry just read (none for an entry over the per-entry limit)."""
    size = sum(a.nbytes for a in arrays.values())
    if size > MEMORY_ENTRY_MAX_BYTES:
        return
    kept = {name: a.copy() for name, a in arrays.items()}
    with _MEMORY_LOCK:
        _MEMORY.pop(path, None)
        _MEMORY[path] = (signature, kept, copy.deepcopy(meta), size)
        while sum(entry[3] for entry in _MEMORY.values()) > MEMORY_MAX_BYTES:
            _MEMORY.popitem(last=False)


def _recalled(path: Path, signature: tuple[int, int]) -> tuple[dict[str, np.ndarray], dict] | None:
    with _MEMORY_LOCK:
        entry = _MEMORY.get(path)
        if entry is None or entry[0] != signature:
            return None
        _MEMORY.move_to_end(path)
    return {name: a.copy() for name, a in entry[1].items()}, copy.deepcopy(entry[2])


def forget(path: Path) -> None:
    """Drop ``path`` from this process's memory of read entries."""
    with _MEMORY_LOCK:
        _MEMORY.pop(Path(path), None)

#: What an array must look like: ``(shape, dtype)``. ``shape`` is a tuple of ints, with
#: ``None`` for any length (its length fixes ``ndim``), or ``None`` for any shape; ``dtype``
#: is a numpy dtype, a one-letter kind (``"f"``, ``"i"``, ``"u"``), or ``None`` for any.
ArraySpec = tuple[tuple[int | None, ...] | None, Any]


def check_arrays(arrays: Mapping[str, np.ndarray],
                 required: tuple[str, ...] | Mapping[str, ArraySpec]) -> list[str]:
    """Problems of ``arrays`` against ``required`` (names, or names -> :data:`ArraySpec`).

    Returns
    -------
    list of str
        One line per missing array or wrong shape/dtype; empty when everything matches.
    """
    specs = required if isinstance(required, Mapping) else dict.fromkeys(required, (None, None))
    problems = []
    for name, (shape, dtype) in specs.items():
        if name not in arrays:
            problems.append(f"{name} is missing")
            continue
        array = arrays[name]
        if shape is not None and (array.ndim != len(shape) or any(
                want is not None and got != want for got, want in zip(array.shape, shape,
                                                                      strict=True))):
            wanted = ", ".join("*" if s is None else str(s) for s in shape)
            problems.append(f"{name} has shape {array.shape}, expected ({wanted}"
                            f"{',' if len(shape) == 1 else ''})")
        if dtype is not None:
            ok = (array.dtype.kind == dtype if isinstance(dtype, str) and len(dtype) == 1
                  else array.dtype == np.dtype(dtype))
            if not ok:
                problems.append(f"{name} has dtype {array.dtype}, expected {dtype}")
    return problems


def default_cache_dir() -> Path | None:
    """The cache directory in force, or ``None`` when caching is disabled."""
    env = os.environ.get("SHAPEBENCH_CACHE")
    if env is not None:
        if env.strip().lower() in {"", "off", "none", "0", "false"}:
            return None
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("shapebench"))


def _array_digest(value: np.ndarray) -> dict[str, Any]:
    return {"__ndarray_sha1__": hashlib.sha1(np.ascontiguousarray(value).tobytes()).hexdigest(),
            "shape": list(value.shape), "dtype": str(value.dtype)}


def _canonical(value: Any) -> Any:
    """Make ``value`` JSON-serialisable in a stable way (for hashing parameters): arrays by
    digest, keys sorted, unknown objects by ``repr``."""
    return jsonable(value, array=_array_digest, fallback=repr, sort_keys=True)


def make_key(kind: str, content_hash: str, params: Mapping[str, Any] | None,
             version: int | str) -> str:
    """The cache key: ``kind/<sha1 of content hash, params and version>``."""
    payload = json.dumps(
        {"kind": kind, "hash": content_hash, "params": _canonical(params or {}),
         "version": str(version)},
        sort_keys=True,
    )
    return f"{kind}/{hashlib.sha1(payload.encode()).hexdigest()}"


class Cache:
    """A folder of ``.npz`` entries.

    Parameters
    ----------
    root : str or Path or None
        Folder for the entries; ``None`` makes a cache that stores nothing (every
        call computes).
    """

    def __init__(self, root: str | os.PathLike | None) -> None:
        self.root = None if root is None else Path(root)

    @classmethod
    def default(cls) -> Cache:
        """The cache at :func:`default_cache_dir`."""
        return cls(default_cache_dir())

    @property
    def enabled(self) -> bool:
        return self.root is not None

    def path_for(self, key: str) -> Path:
        if self.root is None:
            raise RuntimeError("cache is disabled")
        return self.root / f"{key}.npz"

    def load(self, key: str) -> tuple[dict[str, np.ndarray], dict] | None:
        """Arrays and metadata of an entry, or ``None`` if absent or unreadable."""
        if self.root is None:
            return None
        path = self.path_for(key)
        try:
            stat = path.stat()
        except OSError:
            return None
        signature = (stat.st_mtime_ns, stat.st_size)
        recalled = _recalled(path, signature)
        if recalled is not None:
            return recalled
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files if name != _META_KEY}
                meta = (json.loads(bytes(data[_META_KEY]).decode())
                        if _META_KEY in data.files else {})
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile,
                json.JSONDecodeError) as exc:
            logger.warning("cache entry %s is corrupt (%s): deleting and recomputing", path, exc)
            forget(path)
            try:
                path.unlink()
            except OSError:
                pass
            return None
        _remember(path, signature, arrays, meta)
        return arrays, meta

    def store(self, key: str, arrays: Mapping[str, np.ndarray],
              meta: Mapping | None = None) -> Path | None:
        """Write an entry atomically; returns its path (``None`` when disabled)."""
        if self.root is None:
            return None
        path = self.path_for(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {name: np.asarray(value) for name, value in arrays.items()}
        meta_json = json.dumps(_canonical(dict(meta or {}))).encode()
        payload[_META_KEY] = np.frombuffer(meta_json, dtype=np.uint8)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as handle:
                np.savez(handle, **payload)
            follow_umask(tmp)
            forget(path)
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        return path

    def get_or_compute(
        self,
        kind: str,
        content_hash: str,
        params: Mapping[str, Any] | None,
        version: int | str,
        compute: Callable[[], Mapping[str, np.ndarray]],
        required: tuple[str, ...] | Mapping[str, ArraySpec] = (),
        meta: Mapping | None = None,
    ) -> dict[str, np.ndarray]:
        """Return the cached arrays for this key, computing and storing them if needed.

        Parameters
        ----------
        kind : str
            A namespace such as ``"spectrum"`` or ``"descriptor/hks"``.
        content_hash : str
            Usually :attr:`Shape.hash`.
        params : mapping
            Everything the result depends on besides the shape.
        version : int or str
            Bump when the computation changes.
        compute : callable
            Returns a mapping of name -> array.
        required : tuple of str, or mapping of str to ArraySpec
            Array names an entry must have to count as valid, or names mapped to the
            ``(shape, dtype)`` each must have (see :func:`check_arrays`); an entry that
            does not match is a miss.
        meta : mapping, optional
            Stored next to the arrays (for provenance).
        """
        key = make_key(kind, content_hash, params, version)
        hit = self.load(key)
        if hit is not None:
            arrays, _ = hit
            problems = check_arrays(arrays, required)
            if not problems:
                logger.debug("cache hit %s", key)
                return arrays
            logger.warning("cache entry %s does not match the request (%s): recomputing",
                           key, "; ".join(problems))
        if self.root is None:
            return {name: np.asarray(value) for name, value in _timed(kind, content_hash, compute).items()}
        # One process computes a key; others wanting it at the same time wait, then read it.
        with _key_lock(self.path_for(key)):
            hit = self.load(key)
            if hit is not None and not check_arrays(hit[0], required):
                return hit[0]
            arrays = {name: np.asarray(value)
                      for name, value in _timed(kind, content_hash, compute).items()}
            self.store(key, arrays, {"kind": kind, "hash": content_hash, "params": params,
                                     "version": version, **dict(meta or {})})
        return arrays

    def ensure(self, kind: str, content_hash: str, params: Mapping[str, Any] | None,
               version: int | str, compute: Callable[[], Mapping[str, np.ndarray]],
               **options: Any) -> bool:
        """Have the entry on disk, computed and stored if it is not there; returns whether
        it was computed (the arguments, and ``required`` and ``meta`` among ``options``,
        are :meth:`get_or_compute`'s).

        An entry already on disk is not read: this is for work done ahead on other
        workers (a map shard's metrics), and the reader that wants the arrays checks them
        (:meth:`get_or_compute` recomputes a bad entry). Without a disk cache nothing
        would be kept, so nothing is computed.
        """
        if self.root is None or self.path_for(make_key(kind, content_hash, params, version)).exists():
            return False
        self.get_or_compute(kind, content_hash, params, version, compute, **options)
        return True


# -- shared work: per-key locks and who paid for what (issue 14) ------------------------
_COMPUTED = threading.local()


def _key_lock(path: Path):
    """A file lock beside an entry (``<entry>.npz.lock``) so a key is computed once."""
    from filelock import FileLock

    path.parent.mkdir(parents=True, exist_ok=True)
    return FileLock(str(path) + ".lock")


def computed_log() -> list[dict]:
    """What this thread computed through a cache miss: ``kind``, ``hash``, ``seconds``
    (wall) and ``cpu_seconds`` (this process's CPU time, all its threads).

    ``seconds`` excludes nested cache computations (a descriptor's spectrum is its own
    entry), so the entries add up to the wall time spent computing. The runner turns
    them into per-shape ``shared:<kind>`` timing rows.
    """
    if not hasattr(_COMPUTED, "log"):
        _COMPUTED.log, _COMPUTED.stack = [], []
    return _COMPUTED.log


def _timed(kind: str, content_hash: str, compute: Callable[[], Mapping[str, np.ndarray]]
           ) -> Mapping[str, np.ndarray]:
    log = computed_log()
    stack = _COMPUTED.stack
    stack.append([0.0, 0.0])  # nested (wall, CPU) seconds
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        arrays = compute()
    finally:
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        inner = stack.pop()
        if stack:
            stack[-1][0] += seconds
            stack[-1][1] += cpu
    log.append({"kind": kind, "hash": content_hash, "seconds": seconds - inner[0],
                "cpu_seconds": cpu - inner[1]})
    return arrays


def resolve_cache(cache: Cache | str | os.PathLike | None | bool) -> Cache:
    """Normalise a ``cache=`` argument: ``True``/``None`` -> default, ``False`` -> disabled."""
    if isinstance(cache, Cache):
        return cache
    if cache is None or cache is True:
        return Cache.default()
    if cache is False:
        return Cache(None)
    return Cache(cache)
