"""Headless mesh rendering in plain matplotlib (Agg): fast enough for 5K-100K faces.

Instead of ``mplot3d`` (slow, and it sorts faces badly), a mesh is drawn as 2D
triangles (a ``TriMesh``, one renderer call for all faces): vertices are rotated to a
view, projected orthographically, faces sorted back to front (painter's algorithm) and
shaded with a headlight (Lambert term on the face normal), then coloured by a
per-vertex scalar. The collection is
rasterized inside vector outputs (SVG), so a figure of several 5K-vertex meshes stays
small while its text and lines stay vector.

Views
-----
Datasets differ in their up axis: FAUST, SCAPE and the synthetic shapes are ``y`` up,
TOSCA is ``z`` up (:data:`UP_AXIS`, by dataset name). The view direction is the
horizontal axis along which the shape is thinnest, so a human is seen from the front
and a quadruped from the side (:func:`choose_view`); the second view is from behind.
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import TriMesh
from matplotlib.colors import Colormap, Normalize
from matplotlib.tri import Triangulation

# Up axis by (a substring of) the dataset's name.
UP_AXIS = {"tosca": "z", "faust": "y", "scape": "y", "synthetic": "y"}


def view_rotation(azimuth: float, elevation: float = 0.0, up: str = "y") -> np.ndarray:
    """A ``(3, 3)`` rotation taking world coordinates to view coordinates (x right, y up,
    z towards the viewer). ``up`` names the world axis that is drawn upwards; azimuth
    0 looks along ``-z`` (``up="y"``) or ``+y`` (``up="z"``)."""
    if up == "y":
        base = np.eye(3)
    elif up == "z":
        base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    else:
        raise ValueError("up must be 'y' or 'z'")
    a, e = np.radians(azimuth), np.radians(elevation)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return rx @ ry @ base


def guess_up_axis(vertices: np.ndarray, dataset: str | None = None) -> str:
    """The world axis drawn upwards: by dataset name (:data:`UP_AXIS`), else ``"y"``
    unless the mesh is clearly tallest along z.

    An extent rule alone is wrong for animals (a y-up dog is longest along z, a z-up
    TOSCA cat longest along y), hence the names first.
    """
    if dataset:
        name = dataset.lower()
        for key, axis in UP_AXIS.items():
            if key in name:
                return axis
    extent = np.ptp(np.asarray(vertices, dtype=np.float64), axis=0)
    return "z" if extent[2] > 1.05 * max(extent[0], extent[1]) else "y"


def choose_view(vertices: np.ndarray, dataset: str | None = None) -> tuple[str, float]:
    """``(up, azimuth)`` of the main view: look along the horizontal axis along which the
    shape is thinnest (front of a standing human, side of a quadruped)."""
    v = np.asarray(vertices, dtype=np.float64)
    up = guess_up_axis(v, dataset)
    spread = v.std(axis=0)
    depth_axis = 2 if up == "y" else 1  # the axis azimuth 0 looks along
    return up, (0.0 if spread[depth_axis] <= spread[0] else 90.0)


def project(vertices: np.ndarray, azimuth: float = 0.0, elevation: float = 0.0,
            up: str = "y") -> np.ndarray:
    """View coordinates ``(n_vertices, 3)`` of the centred mesh (z towards the viewer)."""
    v = np.asarray(vertices, dtype=np.float64)
    return (v - v.mean(axis=0)) @ view_rotation(azimuth, elevation, up).T


def visible_vertices(vertices: np.ndarray, faces: np.ndarray, index: np.ndarray,
                     azimuth: float = 0.0, elevation: float = 0.0, up: str = "y",
                     tolerance: float = 0.01) -> np.ndarray:
    """Whether each vertex in ``index`` is seen from the view (not behind a face).

    Exact for the orthographic view up to ``tolerance`` (a fraction of the bounding-box
    diagonal): a vertex is hidden when a face covering its image is nearer the viewer.

    Returns
    -------
    (len(index),) bool
    """
    p = project(vertices, azimuth, elevation, up)
    tri = p[np.asarray(faces, dtype=np.int64)]
    eps = tolerance * float(np.linalg.norm(np.ptp(p, axis=0)))
    lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    index = np.asarray(index, dtype=np.int64)
    out = np.ones(len(index), dtype=bool)
    # all (point, face) pairs whose bounding box covers the point, a block of points at
    # a time (at most ~4M pairs tested at once)
    block = max(1, 4_000_000 // max(len(tri), 1))
    for start in range(0, len(index), block):
        pts = p[index[start:start + block]]
        x, y = pts[:, 0:1], pts[:, 1:2]
        n, f = np.nonzero((lo[:, 0] <= x) & (x <= hi[:, 0]) & (lo[:, 1] <= y) & (y <= hi[:, 1]))
        if not len(n):
            continue
        pa, pb, pc = tri[f, 0], tri[f, 1], tri[f, 2]
        xs, ys, zs = pts[n, 0], pts[n, 1], pts[n, 2]
        det = (pb[:, 1] - pc[:, 1]) * (pa[:, 0] - pc[:, 0]) + (pc[:, 0] - pb[:, 0]) * (pa[:, 1] - pc[:, 1])
        ok = np.abs(det) > 1e-18
        det = np.where(ok, det, 1.0)
        l1 = ((pb[:, 1] - pc[:, 1]) * (xs - pc[:, 0]) + (pc[:, 0] - pb[:, 0]) * (ys - pc[:, 1])) / det
        l2 = ((pc[:, 1] - pa[:, 1]) * (xs - pc[:, 0]) + (pa[:, 0] - pc[:, 0]) * (ys - pc[:, 1])) / det
        l3 = 1.0 - l1 - l2
        inside = ok & (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
        depth = l1 * pa[:, 2] + l2 * pb[:, 2] + l3 * pc[:, 2]
        hidden = np.zeros(len(pts), dtype=bool)
        hidden[n[inside & (depth > zs + eps)]] = True
        out[start:start + block] = ~hidden
    return out


def draw_mesh(ax: Axes, vertices: np.ndarray, faces: np.ndarray, values: np.ndarray | None = None,
              *, cmap: str | Colormap = "RdBu_r", norm: Normalize | None = None,
              azimuth: float = 0.0, elevation: float = 0.0, up: str | None = None,
              base_color: tuple[float, float, float] = (0.8, 0.8, 0.82),
              face_colors: np.ndarray | None = None, offset: tuple[float, float] = (0.0, 0.0),
              autoscale: bool = True) -> np.ndarray:
    """Draw a shaded mesh on a 2D axes; return the projection ``(n_vertices, 2)``.

    Parameters
    ----------
    vertices : (n_vertices, 3) float
    faces : (n_faces, 3) int
    values : (n_vertices,) float, optional
        Per-vertex scalar mapped through ``cmap``/``norm`` (face colour = mean of its
        vertices).
    up : "y" or "z", optional
        World axis drawn upwards (default: :func:`guess_up_axis`).
    face_colors : (n_faces, 3) float, optional
        Explicit RGB per face (overrides ``values``).
    offset : (float, float)
        Shift of the drawing in view coordinates (to place shapes side by side).
    autoscale : bool
        Fit the axes limits to this mesh (off when drawing several meshes on one axes:
        the caller sets the limits, the collection does not update the data limits).
    """
    import matplotlib

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"draw_mesh: expected (n, 3) vertices and (m, 3) faces, got "
                         f"{v.shape} and {f.shape}")
    up = up or guess_up_axis(v)
    p = project(v, azimuth, elevation, up)
    p[:, 0] += offset[0]
    p[:, 1] += offset[1]
    tri = p[f]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1)
    nz = np.divide(normals[:, 2], length, out=np.zeros_like(length), where=length > 0)
    shade = 0.35 + 0.65 * np.abs(nz)
    if face_colors is not None:
        rgb = np.asarray(face_colors, dtype=np.float64)[:, :3]
    elif values is not None:
        cmap = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
        values = np.asarray(values, dtype=np.float64)
        norm = norm or Normalize(float(np.nanmin(values)), float(np.nanmax(values)))
        rgb = cmap(norm(values[f].mean(axis=1)))[:, :3]
    else:
        rgb = np.tile(np.asarray(base_color, dtype=np.float64), (len(f), 1))
    rgb = np.clip(rgb * shade[:, None], 0, 1)
    order = np.argsort(tri[:, :, 2].mean(axis=1))  # far to near
    # flat-shaded triangles in one call of the renderer (Agg's draw_gouraud_triangles,
    # with the three corners of a face in its colour): a few times faster than a
    # PolyCollection's path per face, and no seams between faces
    corners = tri[order][:, :, :2].reshape(-1, 2)
    triangulation = Triangulation(corners[:, 0], corners[:, 1],
                                  np.arange(len(corners), dtype=np.int64).reshape(-1, 3))
    colours = np.repeat(np.column_stack([rgb[order], np.ones(len(f))]), 3, axis=0)
    mesh = TriMesh(triangulation, facecolors=colours, linewidths=0.0)
    mesh.set_rasterized(True)
    ax.add_collection(mesh, autolim=False)  # limits are set below, or by the caller
    ax.set_aspect("equal")
    ax.set_axis_off()
    if not autoscale:
        return p[:, :2]
    lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
    pad = 0.03 * float(np.max(hi - lo))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    return p[:, :2]
