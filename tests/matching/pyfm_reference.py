"""pyFM's standard pipeline on the project's eigenpairs (test helper; pyFM is a dev dependency).

Settings (pyfmaps 1.3.x, as in issue 11): ``preprocess(n_descr=100, descr_type="WKS")``
(its own WKS, from the eigenpairs given here), ``fit(K=30, w_descr=1, w_lap=1e-1,
w_dcomm=1, w_orient=1)``, then ``zoomout_refine(nit=14, step=5)`` (30 -> 100).

pyFM's ``FM_12`` maps functions of ``mesh1`` to ``mesh2`` and its point maps go from
``mesh2`` to ``mesh1``; for a map ``X -> Y`` it gets ``mesh1 = Y``, ``mesh2 = X``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

PYFM_FIT = {"K": 30, "w_descr": 1, "w_lap": 1e-1, "w_dcomm": 1, "w_orient": 1}
PYFM_ZOOMOUT = {"nit": 14, "step": 5}
PYFM_PREPROCESS = {"n_descr": 100, "descr_type": "WKS"}


def _trimesh(shape, spectrum):
    from pyFM.mesh import TriMesh

    mesh = TriMesh(np.asarray(shape.vertices, dtype=np.float64), np.asarray(shape.faces))
    mesh.mass = sp.diags(np.asarray(spectrum.mass)).tocsc()
    mesh.eigenvalues = np.array(spectrum.evals, dtype=np.float64)
    mesh.eigenvectors = np.array(spectrum.evecs, dtype=np.float64)
    return mesh


def pyfm_pipeline(shape_x, spectrum_x, shape_y, spectrum_y) -> tuple[np.ndarray, np.ndarray]:
    """``(initial point map, ZoomOut point map)``, each ``(n_x,) int``, ``X -> Y``."""
    from pyFM.functional import FunctionalMapping
    from pyFM.spectral import FM_to_p2p

    model = FunctionalMapping(_trimesh(shape_y, spectrum_y), _trimesh(shape_x, spectrum_x))
    model.preprocess(k_process=spectrum_x.k, verbose=False, **PYFM_PREPROCESS)
    model.fit(**PYFM_FIT)
    initial = model.get_p2p()
    refined = model.zoomout_refine(**PYFM_ZOOMOUT)
    final = FM_to_p2p(refined, model.mesh1.eigenvectors, model.mesh2.eigenvectors)
    return np.asarray(initial), np.asarray(final)
