"""Versions in ids (issue 26): a plugin's version, distribution and file hash enter its cells.

The probes of the issue: a plugin matcher changed from nearest neighbours (v1) to a
random map (v2) and re-run into the same ``--out`` was served from the v1 cells; a
descriptor loaded from a ``.py`` file never hit the cache in another process (its module
name carried a per-process random hash). Built-in fit ids must not move (the lead's
fits are cached under them): one of each learned built-in is pinned here.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from shapebench.evaluation.config import config_from_dict
from shapebench.run.plan import make_plan
from shapebench.run.runner import run_benchmark

V1 = '''
import numpy as np
from shapebench.matching.base import Matcher, MatcherInfo
from shapebench.matching.nn import Correspondence


class PlugMatcher(Matcher):
    info = MatcherInfo(name="plugm", version="{version}")

    def __init__(self):
        pass

    def match(self, source, target, queries=None, seed=0):
        src = np.arange(source.n_vertices, dtype=np.int64)
        {body}
        return Correspondence(src, tgt.astype(np.int64), np.zeros(len(src)), "plugm")
'''
NEAREST = ("from shapebench.matching.nn import nearest_target; "
           "tgt = nearest_target(source.descriptors, target.descriptors)[0]")
RANDOM = "tgt = np.random.default_rng(seed).integers(0, target.n_vertices, len(src))"


def write_matcher(path: Path, version: str, body: str) -> None:
    path.write_text(V1.format(version=version, body=body))


def _score(results) -> float:
    s = results.scores
    row = s[(s.matcher != "nn") & (s.metric == "mean_error") & (s.normalization == "sqrt_area")]
    return float(row["value"].iloc[0])


def test_a_new_matcher_plugin_version_recomputes_its_cells(tmp_path, tiny_config):
    plugin = tmp_path / "plug_matcher.py"
    write_matcher(plugin, "1", NEAREST)
    out = tmp_path / "run"
    config = tiny_config(matchers=[{"name": "nn"}, {"name": f"{plugin}:PlugMatcher",
                                                    "label": "plugm"}])
    first = run_benchmark(config_from_dict(config), out, progress=False)
    nearest = _score(first)
    write_matcher(plugin, "2", RANDOM)  # v2: a random map
    second = run_benchmark(config_from_dict(config), out, progress=False)
    assert _score(second) != nearest  # recomputed, not served from the v1 cell
    fresh = run_benchmark(config_from_dict(config), tmp_path / "fresh", progress=False)
    assert _score(second) == _score(fresh)


def test_an_edited_plugin_file_is_a_new_cell_even_without_a_version_bump(tmp_path, tiny_config):
    plugin = tmp_path / "plug_matcher.py"
    write_matcher(plugin, "1", NEAREST)
    config = config_from_dict(tiny_config(matchers=[{"name": f"{plugin}:PlugMatcher"}]))
    before = {c.cell_id for c in make_plan(config).cells if c.kind == "match"}
    write_matcher(plugin, "1", RANDOM)
    after = {c.cell_id for c in make_plan(config).cells if c.kind == "match"}
    assert before.isdisjoint(after)
    cell = next(c for c in make_plan(config).cells if c.kind == "match")
    (step,) = cell.provenance["matcher"]["steps"]
    assert step["version"] == "1" and step["distribution"].startswith("file-sha1:")


PINNED = {  # computed on 558b734 (before issue 26): built-in ids must not move
    "descriptor hks": "synthetic__hks__desc__bc01089862",
    "match hks nn": "synthetic__hks__nn__f143c5005e",
    "match hks fmap+zoomout": "synthetic__hks__fmap-zoomout__c37ad04af5",
    "method rf": "synthetic__rf__method__96d06a9177",
    "fit osd": "osd__f13a94980e1d1b07",
    "fit diffusionnet": "diffusionnet__93f4ad8bafb5312e",
    "fit triplet_cnn": "triplet_cnn__1d0d8bb4b191703a",
}


def test_builtin_cell_and_fit_ids_are_those_of_558b734():
    config = config_from_dict({
        "name": "pin", "seed": 0, "max_queries": 50,
        "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 2}],
        "descriptors": [{"name": "hks"}, {"name": "osd", "params": {"n_components": 8}},
                        {"name": "diffusionnet"},
                        {"name": "triplet_cnn", "params": {"recipe": "paper"}}],
        "matchers": [{"name": "nn"}, {"name": "fmap+zoomout"}],
        "methods": [{"name": "rf", "params": {"n_classes": 50, "n_estimators": 3}}]})
    plan = make_plan(config)
    ids = {c.cell_id for c in plan.cells} | {f.fit_id for f in plan.fits}
    missing = {k: v for k, v in PINNED.items() if v not in ids}
    assert not missing, f"built-in ids moved: {missing}"


DESCRIPTOR = '''
import numpy as np
from shapebench.descriptors.base import Descriptor, DescriptorInfo


class FileDesc(Descriptor):
    info = DescriptorInfo(name="filedesc", kind="extrinsic")

    def __init__(self, scale: float = 1.0):
        self.scale = scale

    def _compute(self, shape):
        return np.asarray(shape.vertices, dtype=np.float32) * self.scale
'''


def test_a_file_descriptor_hits_the_cache_in_another_process(tmp_path):
    from shapebench.geometry.io import write_mesh
    from shapebench.geometry.primitives import icosphere

    plugin = tmp_path / "file_desc.py"
    plugin.write_text(DESCRIPTOR)
    mesh = tmp_path / "sphere.off"
    write_mesh(mesh, icosphere(2))
    cache = tmp_path / "cache"
    env = {**os.environ, "SHAPEBENCH_CACHE": str(cache)}
    for i in range(2):
        done = subprocess.run(
            [sys.executable, "-m", "shapebench", "descriptors", "compute",
             f"{plugin}:FileDesc", str(mesh), "--out", str(tmp_path / f"d{i}.npy")],
            env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
    entries = [p for p in cache.rglob("*.npz") if "filedesc" in str(p)]
    assert len(entries) == 1, entries  # the second process read the first one's entry
    np.testing.assert_array_equal(np.load(tmp_path / "d0.npy"), np.load(tmp_path / "d1.npy"))


def test_the_file_module_name_is_stable_and_follows_the_contents(tmp_path):
    from shapebench.core.plugins import file_module_name

    path = tmp_path / "p.py"
    path.write_text("x = 1\n")
    code = textwrap.dedent(f"""
        from pathlib import Path
        from shapebench.core.plugins import file_module_name
        print(file_module_name(Path({str(path)!r})))
    """)
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True).stdout.strip()
    assert other == file_module_name(path)
    path.write_text("x = 2\n")
    assert file_module_name(path) != other
