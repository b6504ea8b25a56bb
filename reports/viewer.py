"""An interactive 3D view for the self-contained HTML report (no network, no library).

The report embeds, once, a small viewer (``templates/viewer.js``, a few kilobytes) that draws
meshes on a ``<canvas>`` with the 2D context: faces rotated, sorted back to front and
shaded with a headlight, as :mod:`shapebench.reports.meshplot` does for the PNGs. It
needs no WebGL (so it also works in a headless or GPU-less browser). Drag to rotate,
wheel to zoom, double-click to reset; a menu picks the scene.

Plotly's ``mesh3d`` would need plotly.js embedded (several megabytes) in every report;
this viewer adds its scenes' arrays and ~5 KB of code. Meshes above
:data:`MAX_FACES` faces are decimated for the page by vertex clustering
(:func:`decimate`).

Scenes are dicts of base64 arrays: ``meshes`` (each ``v`` float32 (n, 3), ``f`` uint32
(m, 3), ``c`` uint8 (n, 3) per-vertex RGB) and optional ``lines`` (``a`` float32 (k, 2,
3) endpoints, ``c`` uint8 (k, 3)).
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping
from importlib import resources
from typing import Any

import numpy as np

MAX_FACES = 6000


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int = MAX_FACES
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex-clustering decimation to at most about ``max_faces`` faces.

    Vertices are merged per cell of a regular grid (cell size grown until the face count
    fits); a merged vertex is the mean of its members. Degenerate and duplicate faces
    are dropped.

    Returns
    -------
    vertices (n', 3), faces (m', 3), and ``index`` (n,): the new vertex of each old one
    (to carry per-vertex values over, e.g. by averaging).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) <= max_faces:
        return v, f, np.arange(len(v))
    extent = float(np.max(np.ptp(v, axis=0))) or 1.0
    cell = extent / np.sqrt(max_faces / 2.0)
    for _ in range(30):
        keys = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
        _, index = np.unique(keys, axis=0, return_inverse=True)
        index = index.ravel()
        new_f = index[f]
        keep = ((new_f[:, 0] != new_f[:, 1]) & (new_f[:, 1] != new_f[:, 2])
                & (new_f[:, 0] != new_f[:, 2]))
        new_f = new_f[keep]
        first = np.unique(np.sort(new_f, axis=1), axis=0, return_index=True)[1]
        new_f = new_f[np.sort(first)]
        if len(new_f) <= max_faces:
            break
        cell *= 1.15
    n = int(index.max()) + 1
    counts = np.bincount(index, minlength=n).astype(np.float64)
    new_v = np.stack([np.bincount(index, weights=v[:, k], minlength=n) for k in range(3)], axis=1)
    return new_v / counts[:, None], new_f, index


def _b64(array: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


class ViewerData:
    """The scenes of a report's viewers, each shape's geometry stored once.

    ``shapes``: id -> ``{"v", "f"}`` (base64 float32 (n, 3), uint32 (m, 3)), decimated
    to :data:`MAX_FACES`; ``views``: viewer key -> list of scenes. A scene is
    ``{"title", "up", "yaw", "meshes": [{"shape", "offset", "c" | "rgb"}], "lines"}``
    with per-vertex colours ``c`` (base64 uint8 (n, 3)) or one ``rgb`` colour.
    """

    def __init__(self, max_faces: int = MAX_FACES) -> None:
        self.max_faces = max_faces
        self.shapes: dict[str, dict[str, Any]] = {}
        self.views: dict[str, list[dict[str, Any]]] = {}
        self._index: dict[str, np.ndarray] = {}

    def shape(self, vertices: np.ndarray, faces: np.ndarray) -> str:
        """The id of a shape (its geometry added once, by content)."""
        import hashlib

        v = np.ascontiguousarray(vertices, dtype=np.float32)
        f = np.ascontiguousarray(faces, dtype=np.int64)
        key = hashlib.sha1(v.tobytes() + f.tobytes()).hexdigest()[:12]
        if key not in self.shapes:
            dv, df, index = decimate(v, f, self.max_faces)
            self.shapes[key] = {"v": _b64(dv, "<f4"), "f": _b64(df, "<u4"), "n_faces": int(len(df))}
            self._index[key] = index
        return key

    def colours(self, shape: str, rgb: np.ndarray) -> str:
        """Per-vertex colours ``rgb`` (n, 3) in [0, 1] of a shape, carried over its decimation."""
        index = self._index[shape]
        c = np.asarray(rgb, dtype=np.float64)[:, :3]
        n = int(index.max()) + 1
        if n != len(c) or not np.array_equal(index, np.arange(len(c))):
            c = np.stack([np.bincount(index, weights=c[:, k], minlength=n) for k in range(3)], axis=1)
            c /= np.bincount(index, minlength=n)[:, None]
        return _b64(np.clip(np.round(255 * c), 0, 255), "u1")

    def add(self, view: str, scene: dict[str, Any]) -> None:
        self.views.setdefault(view, []).append(scene)

    def payload(self) -> dict[str, Any]:
        return {"shapes": self.shapes, "views": self.views}


def lines_payload(a: np.ndarray, b: np.ndarray, colours: np.ndarray) -> dict[str, str]:
    """Segments from ``a`` (k, 3) to ``b`` (k, 3), ``colours`` (k, 3) in [0, 1]."""
    ends = np.stack([np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)], axis=1)
    return {"a": _b64(ends, "<f4"), "c": _b64(np.clip(np.round(255 * np.asarray(colours)[:, :3]),
                                                       0, 255), "u1")}


VIEWER_CSS = """
.sb-viewer { border: 1px solid #ddd; padding: 0.5em; margin: 1em 0; background: #fff; }
.sb-viewer canvas { width: 100%; height: 460px; display: block; background: #fbfbfc; cursor: grab; }
.sb-viewer .sb-bar { font-size: 0.88em; color: #555; margin-bottom: 0.3em; }
"""

def viewer_js() -> str:
    """The viewer's code (``templates/viewer.js``): it reads every ``.sb-viewer`` block's
    scenes from the JSON in ``#sb-viewer-data``."""
    return resources.files("shapebench.reports").joinpath("templates", "viewer.js").read_text(
        encoding="utf-8")


def viewer_block(key: str, caption: str) -> str:
    """The HTML of one viewer (its scenes are ``data[key]`` in :func:`viewer_data_script`)."""
    return (f'<figure class="sb-viewer" data-key="{html.escape(key)}"><div class="sb-bar">'
            f'<label>scene <select aria-label="scene"></select></label> · drag to rotate, wheel to '
            f'zoom, double-click to reset</div><canvas></canvas><figcaption>{html.escape(caption)}'
            "</figcaption></figure>")


def viewer_data_script(data: Mapping[str, Any]) -> str:
    """The scenes (JSON, ``</`` escaped) and the viewer's code, to be placed once after
    every :func:`viewer_block`."""
    # no "<", ">" or "&" in the script element: nothing in a label (``</script>``,
    # ``<!--<script>``, ``]]>``) can end it or switch the HTML parser's script state
    payload = (json.dumps(data, separators=(",", ":")).replace("<", "\\u003c")
               .replace(">", "\\u003e").replace("&", "\\u0026"))
    return (f'<script type="application/json" id="sb-viewer-data">{payload}</script>\n'
            f"<script>{viewer_js()}</script>")
