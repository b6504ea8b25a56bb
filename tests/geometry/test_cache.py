"""The disk cache: hits served from disk, corrupt entries detected, logged and recomputed."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from shapebench.geometry import geodesics, spectrum
from shapebench.geometry.cache import Cache, check_arrays, make_key, resolve_cache
from shapebench.geometry.geodesics import all_pairs
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.spectrum import compute_spectrum


@pytest.fixture
def mesh():
    return icosphere(2)


@pytest.fixture
def counted_geodesics(monkeypatch):
    """Count calls of GeodesicSolver.distances (the expensive part of all_pairs)."""
    calls = {"n": 0}
    original = geodesics.GeodesicSolver.distances

    def counting(self, sources):
        calls["n"] += 1
        return original(self, sources)

    monkeypatch.setattr(geodesics.GeodesicSolver, "distances", counting)
    return calls


@pytest.fixture
def counted_eigensolver(monkeypatch):
    calls = {"n": 0}
    original = spectrum.solve_eigenproblem

    def counting(*args, **kwargs):
        calls["n"] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(spectrum, "solve_eigenproblem", counting)
    return calls


def _entries(root):
    return sorted(p for p in root.rglob("*.npz") if not p.name.startswith(".tmp-"))


def test_all_pairs_second_call_is_served_from_disk(tmp_path, mesh, counted_geodesics):
    cache = Cache(tmp_path)
    first = all_pairs(mesh, "fmm", block_size=64, cache=cache, progress=False)
    n_first = counted_geodesics["n"]
    assert n_first == 3  # 162 sources in blocks of 64
    assert len(_entries(tmp_path)) == 1
    second = all_pairs(mesh, "fmm", block_size=64, cache=cache, progress=False)
    assert counted_geodesics["n"] == n_first  # nothing recomputed
    np.testing.assert_array_equal(first, second)
    # Another method (or geometry) is another entry.
    all_pairs(mesh, "dijkstra", cache=cache, progress=False)
    assert counted_geodesics["n"] == n_first + 1
    all_pairs(mesh.scaled(2.0), "fmm", cache=cache, progress=False)
    assert counted_geodesics["n"] == n_first + 2
    assert len(_entries(tmp_path)) == 3


def test_truncated_entry_is_detected_logged_and_recomputed(tmp_path, mesh, counted_geodesics,
                                                           caplog):
    cache = Cache(tmp_path)
    first = all_pairs(mesh, "fmm", cache=cache, progress=False)
    (entry,) = _entries(tmp_path)
    data = entry.read_bytes()
    entry.write_bytes(data[: len(data) // 2])
    n_before = counted_geodesics["n"]
    with caplog.at_level(logging.WARNING, logger="shapebench.geometry.cache"):
        again = all_pairs(mesh, "fmm", cache=cache, progress=False)
    assert "corrupt" in caplog.text and entry.name in caplog.text
    assert counted_geodesics["n"] > n_before
    np.testing.assert_array_equal(first, again)
    assert entry.stat().st_size == len(data)  # rewritten whole
    # ...and the rewritten entry serves the next call.
    n_after = counted_geodesics["n"]
    all_pairs(mesh, "fmm", cache=cache, progress=False)
    assert counted_geodesics["n"] == n_after


def test_spectrum_is_cached_and_corruption_recovered(tmp_path, mesh, counted_eigensolver,
                                                     caplog):
    cache = Cache(tmp_path)
    a = compute_spectrum(mesh, k=10, cache=cache)
    b = compute_spectrum(mesh, k=10, cache=cache)
    assert counted_eigensolver["n"] == 1
    np.testing.assert_array_equal(a.evecs, b.evecs)
    assert a.solver == b.solver
    compute_spectrum(mesh, k=12, cache=cache)
    assert counted_eigensolver["n"] == 2
    for entry in _entries(tmp_path):
        entry.write_bytes(b"not a zip file")
    with caplog.at_level(logging.WARNING):
        c = compute_spectrum(mesh, k=10, cache=cache)
    assert counted_eigensolver["n"] == 3
    assert "corrupt" in caplog.text
    np.testing.assert_array_equal(a.evals, c.evals)


def test_entry_missing_arrays_is_recomputed(tmp_path, caplog):
    cache = Cache(tmp_path)
    key = make_key("thing", "abc", {"p": 1}, 1)
    cache.store(key, {"x": np.arange(3)})
    calls = []

    def compute():
        calls.append(1)
        return {"x": np.arange(3), "y": np.ones(2)}

    with caplog.at_level(logging.WARNING):
        out = cache.get_or_compute("thing", "abc", {"p": 1}, 1, compute, required=("x", "y"))
    assert calls == [1] and set(out) == {"x", "y"}
    assert "y is missing" in caplog.text


def test_planted_descriptor_entry_of_wrong_shape_is_a_miss(tmp_path, caplog):
    """Probe 7: a (3, 7) all-NaN entry under the right key was returned for a 12-vertex mesh."""
    from shapebench.descriptors.registry import make_descriptor
    from shapebench.geometry.primitives import icosphere

    mesh = icosphere(0)
    descriptor = make_descriptor("hks")
    cache = Cache(tmp_path)
    key = make_key(f"descriptor/{descriptor.info.name}", mesh.hash, descriptor.cache_params(),
                   descriptor.info.version)
    cache.store(key, {"descriptor": np.full((3, 7), np.nan, dtype=np.float32)})
    with caplog.at_level(logging.WARNING):
        out = descriptor.compute_cached(mesh, cache=cache)
    assert out.shape[0] == mesh.n_vertices and np.isfinite(out).all()
    assert "descriptor has shape (3, 7), expected (12, *)" in caplog.text
    # the bad entry was overwritten: the next call is a clean hit
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        np.testing.assert_array_equal(descriptor.compute_cached(mesh, cache=cache), out)
    assert "does not match" not in caplog.text


def test_check_arrays_shapes_and_dtypes():
    arrays = {"a": np.zeros((4, 3)), "b": np.zeros(5, dtype=np.int32)}
    assert check_arrays(arrays, {"a": ((4, None), "f"), "b": ((None,), np.int32)}) == []
    assert check_arrays(arrays, {"a": ((4, 3, 1), None)}) == [
        "a has shape (4, 3), expected (4, 3, 1)"]
    assert check_arrays(arrays, {"b": (None, np.int64), "c": (None, None)}) == [
        "b has dtype int32, expected <class 'numpy.int64'>", "c is missing"]
    assert check_arrays(arrays, {"b": ((5,), "f")}) == ["b has dtype int32, expected f"]


def test_keys_and_disabled_cache(tmp_path):
    assert make_key("k", "h", {"a": 1, "b": 2}, 1) == make_key("k", "h", {"b": 2, "a": 1}, 1)
    assert make_key("k", "h", {"a": 1}, 1) != make_key("k", "h", {"a": 1}, 2)
    assert make_key("k", "h", {"a": 1}, 1) != make_key("k", "h", {"a": 2}, 1)
    off = resolve_cache(False)
    assert not off.enabled
    calls = []
    for _ in range(2):
        off.get_or_compute("k", "h", {}, 1, lambda: calls.append(1) or {"x": np.zeros(1)})
    assert len(calls) == 2
    assert resolve_cache(tmp_path).root == tmp_path
    # No temporary files are left behind by a store.
    Cache(tmp_path).store("k/x", {"a": np.zeros(4)})
    assert [p.name for p in (tmp_path / "k").iterdir()] == ["x.npz"]


def test_entries_read_once_per_process_are_served_from_memory(tmp_path, monkeypatch):
    from shapebench.geometry import cache as cache_module

    monkeypatch.setattr(cache_module, "_MEMORY", cache_module.OrderedDict())
    reads = []
    real_load = np.load
    monkeypatch.setattr(cache_module.np, "load", lambda *a, **k: reads.append(1) or real_load(*a, **k))
    cache = Cache(tmp_path)
    key = make_key("thing", "abc", {"p": 1}, 1)
    cache.store(key, {"x": np.arange(6.0)}, {"note": "first"})
    first, meta = cache.load(key)
    assert len(reads) == 1 and meta["note"] == "first"
    first["x"][:] = -1  # a caller's edit stays its own
    again, meta = cache.load(key)
    assert len(reads) == 1  # from memory
    np.testing.assert_array_equal(again["x"], np.arange(6.0))
    assert meta["note"] == "first"
    # A rewrite of the entry (another process's, or this one's) is read from disk again.
    cache.store(key, {"x": np.arange(7.0)}, {"note": "second"})
    third, meta = cache.load(key)
    assert len(reads) == 2 and third["x"].size == 7 and meta["note"] == "second"
    # An entry over the per-entry limit is read from disk every time.
    monkeypatch.setattr(cache_module, "MEMORY_ENTRY_MAX_BYTES", 40)
    big = make_key("thing", "big", {}, 1)
    cache.store(big, {"x": np.zeros(6)})
    cache.load(big)
    cache.load(big)
    assert len(reads) == 4
    # The total is bounded: the least recently used entry goes first.
    monkeypatch.setattr(cache_module, "MEMORY_ENTRY_MAX_BYTES", 1 << 20)
    monkeypatch.setattr(cache_module, "MEMORY_MAX_BYTES", 100)
    keys = [make_key("thing", str(i), {}, 1) for i in range(3)]
    for k in keys:
        cache.store(k, {"x": np.zeros(6)})  # 48 bytes each
        cache.load(k)
    assert [p.stem for p in cache_module._MEMORY] == [cache.path_for(k).stem for k in keys[1:]]


def test_ensure_computes_a_missing_entry_and_never_reads_a_present_one(tmp_path, monkeypatch):
    """``Cache.ensure``: a missing entry is computed and stored (``True``), one on disk is
    neither recomputed nor read (``False``), and without a disk cache nothing runs."""
    from shapebench.geometry import cache as cache_module

    monkeypatch.setattr(cache_module, "_MEMORY", cache_module.OrderedDict())
    cache, calls = Cache(tmp_path), []
    compute = lambda: calls.append(1) or {"x": np.arange(5.0)}  # noqa: E731
    assert cache.ensure("kind", "h", {"p": 1}, 1, compute, required=("x",)) is True
    assert len(calls) == 1
    reads = []
    real_load = np.load
    monkeypatch.setattr(cache_module.np, "load", lambda *a, **k: reads.append(1) or real_load(*a, **k))
    assert cache.ensure("kind", "h", {"p": 1}, 1, compute, required=("x",)) is False
    assert len(calls) == 1 and reads == []  # not recomputed, not read
    got = cache.get_or_compute("kind", "h", {"p": 1}, 1, compute, required=("x",))
    np.testing.assert_array_equal(got["x"], np.arange(5.0))
    assert len(calls) == 1 and len(reads) == 1  # the reader reads what ensure stored
    assert cache.ensure("kind", "h", {"p": 2}, 1, compute) is True  # other params: a new entry
    assert len(calls) == 2
    assert resolve_cache(False).ensure("kind", "h", {}, 1, compute) is False
    assert len(calls) == 2


def test_ensured_geodesic_rows_are_what_the_reader_gets(tmp_path, monkeypatch):
    """``pair.ensure_geodesic_rows`` stores the rows ``pair.geodesic_rows`` then reads
    without solving again; a second ensure solves nothing."""
    from shapebench.evaluation import pair as pair_module

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path))
    shape = icosphere(2)
    solves = []
    real = pair_module.GeodesicSolver.distances
    monkeypatch.setattr(pair_module.GeodesicSolver, "distances",
                        lambda self, s: solves.append(len(s)) or real(self, s))
    sources = np.array([0, 5, 17])
    assert pair_module.ensure_geodesic_rows(shape, sources, "heat") is True
    assert pair_module.ensure_geodesic_rows(shape, sources, "heat") is False
    assert solves == [3]
    rows, solver = pair_module.geodesic_rows(shape, sources, "heat")
    assert solves == [3] and rows.shape == (3, shape.n_vertices) and solver.startswith("heat")
    np.testing.assert_allclose(rows[:, sources].diagonal(), 0.0, atol=1e-6)


def test_the_geodesic_diameter_normaliser_is_cached_on_disk(tmp_path, monkeypatch):
    """The ``geodesic_diameter`` normaliser is solved once and read from disk by another
    process (its in-process memo cleared here), to the same value; a different shape
    (or method) is solved anew."""
    from shapebench.evaluation import pair as pair_module
    from shapebench.geometry.geodesics import geodesic_diameter

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path))
    solved = []
    monkeypatch.setattr(pair_module, "geodesic_diameter",
                        lambda *a, **k: solved.append(1) or geodesic_diameter(*a, **k))
    pair_module._diameter.cache_clear()
    shape = icosphere(2)
    first = pair_module.normalisers(shape, "heat")["geodesic_diameter"]
    pair_module._diameter.cache_clear()  # as in another worker process
    again = pair_module.normalisers(shape, "heat")["geodesic_diameter"]
    assert solved == [1] and again == first
    assert first == pytest.approx(geodesic_diameter(shape, method="heat"))
    pair_module.normalisers(icosphere(1), "heat")
    pair_module.normalisers(shape, "fmm")
    assert len(solved) == 3
    pair_module._diameter.cache_clear()
