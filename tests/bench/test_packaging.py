"""The wheel holds only the ``shapebench`` package (plus its metadata) and its data files."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_wheel_contains_only_shapebench(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path), str(REPO)], check=True, timeout=600)
    (wheel,) = tmp_path.glob("shapebench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    outside = [n for n in names if not n.startswith(("shapebench/", "shapebench-"))]
    assert outside == []
    for required in ("shapebench/__init__.py", "shapebench/cli/__init__.py",
                     "shapebench/core/plugins.py", "shapebench/evaluation/stages.py",
                     "shapebench/kinds/table.py", "shapebench/run/runner.py",
                     "shapebench/templates/metric.py.tmpl", "shapebench/builtins.toml",
                     "shapebench/geometry/shape.py",
                     "shapebench/datasets/synthetic.py", "shapebench/descriptors/registry.py",
                     "shapebench/descriptors/triplet_cnn/__init__.py", "shapebench/matching/cmc.py",
                     "shapebench/reports/report.py", "shapebench/configs/quick.toml",
                     "shapebench/configs/paper.toml", "shapebench/reports/templates/report.html"):
        assert required in names, required
    # no test, data or mesh files ride along
    assert not [n for n in names if n.endswith((".off", ".ply", ".obj", ".vts", ".npz"))]
    assert not [n for n in names if "/tests/" in n]
