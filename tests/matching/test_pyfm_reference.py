"""The project's ``fmap+zoomout`` against pyFM's standard pipeline, same eigenpairs.

Settings: pyFM as in :mod:`pyfm_reference` (``fit(K=30, w_descr=1, w_lap=1e-1, w_dcomm=1,
w_orient=1)``, ``zoomout_refine(nit=14, step=5)``, its own WKS with ``n_descr=100``). The
project: ``make_matcher("fmap+zoomout")`` with its defaults (fmap k = 30 with the same
weights and pyFM 1.3's canonical term scales; ZoomOut 30 -> 140 by 5) on its WKS: recipe
``aubry2011`` on the synthetic pair, and on FAUST_r recipe ``"pyfm"``, the descriptor pyFM
computes for itself (100 energies on 128 eigenpairs). Both get the same eigenpairs
(``compute_spectrum``, k = 200, cotan) and are scored by the same geodesics.
"""

from __future__ import annotations

import importlib.util
import logging
import sys
from pathlib import Path

import numpy as np
import pytest

from shapebench.descriptors.spectral import WKS
from shapebench.geometry.geodesics import GeodesicSolver
from shapebench.geometry.spectrum import compute_spectrum
from shapebench.matching.base import MatchInput
from shapebench.matching.registry import make_matcher

sys.path.insert(0, str(Path(__file__).parent))
from pyfm_reference import pyfm_pipeline  # noqa: E402

pytestmark = pytest.mark.skipif(importlib.util.find_spec("pyFM") is None,
                                reason="pyFM (pip install pyfmaps) not installed")
logger = logging.getLogger(__name__)


def _ours(shape_x, spec_x, shape_y, spec_y, recipe: str = "aubry2011", **params) -> np.ndarray:
    w = WKS(recipe=recipe)
    src = MatchInput(shape_x, w.compute_from_spectrum(spec_x), lambda: spec_x)
    tgt = MatchInput(shape_y, w.compute_from_spectrum(spec_y), lambda: spec_y)
    return make_matcher("fmap+zoomout", **params).match(src, tgt).target


def _mean_error(point_map, gt_x, gt_y, rows_y, scale) -> float:
    return float(np.mean(rows_y[np.arange(len(gt_y)), point_map[gt_x]]) / scale)


@pytest.mark.slow  # ~60 s on 2 cores: two full ZoomOut refinements (ours and pyFM's)
def test_synthetic_pair_no_worse_than_pyfm():
    """Two poses of a built-in synthetic human, remeshed independently (near-isometric)."""
    from shapebench.datasets.synthetic import generate_record

    a = generate_record("human", 0, 0, n_vertices=1500, remesh=True)
    b = generate_record("human", 0, 1, n_vertices=1500, remesh=True)
    x, y = a.shape, b.shape
    sx, sy = compute_spectrum(x, k=200), compute_spectrum(y, k=200)
    ok = (a.template_to_vertex >= 0) & (b.template_to_vertex >= 0)
    gt_x, gt_y = a.template_to_vertex[ok], b.template_to_vertex[ok]
    rows = GeodesicSolver(y, "fmm").distances(gt_y).distances
    scale = np.sqrt(y.area)
    ours = _mean_error(_ours(x, sx, y, sy), gt_x, gt_y, rows, scale)
    same_schedule = _mean_error(_ours(x, sx, y, sy, k_end=100), gt_x, gt_y, rows, scale)
    initial, final = pyfm_pipeline(x, sx, y, sy)
    theirs = _mean_error(final, gt_x, gt_y, rows, scale)
    logger.info("synthetic: ours %.4f (k_end 100: %.4f), pyFM %.4f (initial %.4f)", ours,
                same_schedule, theirs, _mean_error(initial, gt_x, gt_y, rows, scale))
    assert ours < 0.05  # the pair is solvable: the comparison means something
    assert ours <= theirs


FAUST_PAIRS = (("tr_reg_086", "tr_reg_089"), ("tr_reg_083", "tr_reg_086"),
               ("tr_reg_080", "tr_reg_084"))


@pytest.mark.realdata
@pytest.mark.slow
def test_faust_r_no_worse_than_pyfm(data_root):
    """3 FAUST_r test pairs, 1,000 ground-truth points each, heat-method geodesics."""
    from shapebench.datasets.vts import read_vts
    from shapebench.geometry.io import read_mesh
    from shapebench.geometry.sampling import farthest_points

    folder = data_root / "SGA18" / "FAUST" / "vtx_5k"
    ours, theirs, theirs_initial = [], [], []
    for a, b in FAUST_PAIRS:
        x, y = read_mesh(folder / f"{a}.off"), read_mesh(folder / f"{b}.off")
        tx = read_vts(folder / "corres" / f"{a}.vts", n_vertices=x.n_vertices)
        ty = read_vts(folder / "corres" / f"{b}.vts", n_vertices=y.n_vertices)
        keep = farthest_points(x.vertices[tx], 1000)
        tx, ty = tx[keep], ty[keep]
        sx, sy = compute_spectrum(x, k=200), compute_spectrum(y, k=200)
        rows = GeodesicSolver(y, "heat").distances(ty).distances
        scale = np.sqrt(y.area)
        ours.append(_mean_error(_ours(x, sx, y, sy, recipe="pyfm"), tx, ty, rows, scale))
        initial, final = pyfm_pipeline(x, sx, y, sy)
        theirs.append(_mean_error(final, tx, ty, rows, scale))
        theirs_initial.append(_mean_error(initial, tx, ty, rows, scale))
    logger.info("FAUST_r: ours %s mean %.4f; pyFM %s mean %.4f (initial mean %.4f)",
                np.round(ours, 4), np.mean(ours), np.round(theirs, 4), np.mean(theirs),
                np.mean(theirs_initial))
    assert np.mean(theirs) < 0.02  # pyFM works here (issue 11 measured 0.0126 on 5 pairs)
    assert np.mean(ours) <= np.mean(theirs)


@pytest.mark.slow
def test_zoomout_from_pyfm_initial_map_reproduces_pyfm_zoomout():
    """Same initial functional map in, same ZoomOut out: the project's :func:`zoomout`
    (30 -> 100 by 5) started from pyFM's ``FM_12`` after ``fit`` gives pyFM's
    ``zoomout_refine(nit=14, step=5)`` point map on (almost) every vertex. So any gap
    between the two pipelines comes from the initial map, not from the refinement."""
    from pyFM.functional import FunctionalMapping
    from pyFM.spectral import FM_to_p2p
    from pyfm_reference import PYFM_FIT, PYFM_PREPROCESS, PYFM_ZOOMOUT, _trimesh

    from shapebench.datasets.synthetic import generate_record
    from shapebench.matching.zoomout import zoomout

    x = generate_record("human", 0, 0, n_vertices=1000, remesh=True).shape
    y = generate_record("human", 0, 1, n_vertices=1000, remesh=True).shape
    sx, sy = compute_spectrum(x, k=130), compute_spectrum(y, k=130)
    model = FunctionalMapping(_trimesh(y, sy), _trimesh(x, sx))
    model.preprocess(k_process=130, verbose=False, **PYFM_PREPROCESS)
    model.fit(**PYFM_FIT)
    theirs = FM_to_p2p(model.zoomout_refine(**PYFM_ZOOMOUT), model.mesh1.eigenvectors,
                       model.mesh2.eigenvectors)
    ours = zoomout(sx.evecs, sy.evecs, 30, 100, 5, fmap=model.FM_12, mass_source=sx.mass,
                   progress=False).point_map
    # float32 nearest-neighbour ties may differ on a handful of vertices
    assert np.mean(ours == np.asarray(theirs)) > 0.99
