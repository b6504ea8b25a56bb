"""The built-in synthetic dataset: deformable humanoids and quadrupeds with exact ground truth.

Everything is generated in code (seeded and cached on disk), so the dataset needs no
download; ``load_synthetic(preset="default")`` is the product's default dataset.

How a shape is made
-------------------
1. **Rest body** of a class (``"human"``: pelvis, spine, chest, neck, head with a nose,
   arms, hands, legs, feet; ``"quadruped"``: a dog with body, neck, head, ears, four
   legs with paws, tail): the smooth union of round cones along a skeleton
   (:mod:`._synthetic_models`), a smooth closed genus-0 surface, left-right symmetric
   about ``x = 0``, in metres with ``y`` up and ``z`` forward.
2. **Template**: that surface meshed by marching cubes (scikit-image), remeshed
   isotropically with pymeshlab to about ``n_vertices`` vertices, and projected back
   onto the exact surface by Newton steps. Its vertices are the *template points*;
   ``Template.mirror`` maps each to the template point nearest its mirror image.
3. **Subject** ``s``: non-isometric changes of bone lengths, widths and girths and of
   the overall size (:func:`subject_parameters`), left-right symmetric.
4. **Pose** ``p``: random joint angles within human (or canine) ranges, redrawn while
   body parts that are apart at rest would touch (:func:`pose_angles`), applied by
   dual-quaternion skinning: a near-isometric deformation. Pose ``p`` has the same
   angles for every subject (as in FAUST).

Steps 3-4 are one smooth map of space (:func:`deform`; the skinning weights are a
function of the rest position, not of a mesh), so the ground truth is exact: without
``remesh`` every shape has the template's connectivity and ``template_to_vertex`` is
the identity. Measured on the "tiny" humans and dogs (heat-method geodesics between the
same template points), two poses of one subject differ by 2-5% on average, two subjects
in one pose by about 10%; the same measure gives 4.5-9% on FAUST_r pose pairs.

Options
-------
``remesh=True``
    Each shape gets its own triangulation, independent of the template's: the template
    vertices are jittered by up to half an edge (back onto the surface), remeshed
    isotropically to the target edge times 0.95-1.05, projected onto the exact surface
    and shuffled; that rest mesh is then deformed by the same map. Vertex counts differ
    by a few percent, and the vertices are as far from the template's (0.35 edge on
    average) as an unrelated sampling's. Ground truth is carried by closest point:
    ``template_to_vertex[k]`` is the shape's vertex nearest to the deformed template
    point ``k`` (never ``-1``; a vertex may serve several template points, and some
    serve none). It lies 0.35 edge from the exact point on average and within the
    longest edge at that vertex.
``noise=sigma``
    Gaussian noise on every vertex coordinate, standard deviation ``sigma`` times the
    shape's mean edge length (applied last; ground truth unchanged).
``n_vertices``
    Template resolution (within ~5%), e.g. 1,000 to 100,000 for scaling studies. The
    rest surface, subjects and poses are the same at every resolution.

Costs (one core, cold cache): the "tiny" preset about 2 s, one remeshed ~3K shape
about 0.6 s, a 100K template about 20 s (a remeshed 100K shape 30 s). Everything is
cached on disk (``geometry/cache.py``; keyed by all options, a hash of the class
definition and :data:`GENERATOR_VERSION`), so a second load takes a fraction of a
second. ``load_synthetic(jobs=2)`` generates missing shapes in parallel.

Splits (documented rule, by index)
----------------------------------
With ``P`` poses: the last ``n_test = 1`` (``P = 2``) or ``max(2, round(0.4 P))``
(``P >= 3``) poses are *test* poses, the ``round(0.2 P)`` before them (``P >= 5``) *val*
poses, the rest *train* poses; with ``S >= 4`` subjects the last ``max(1, round(0.2 S))``
subjects are also held out (all their shapes go to *test*). So test poses are never seen
in training. ``test_pairs``: every unordered same-class pair of the test split, in record
order (the first is two poses of subject 0). ``P = 1`` puts everything in *test*.

Names are ``"{class}_s{subject}_p{pose}"`` (``"human_s0_p3"``); ``group`` is the class;
``metadata`` holds ``subject``, ``pose``, ``class``, ``seed``, ``remeshed``, ``noise``.

Example
-------
>>> from shapebench.datasets.synthetic import load_synthetic, generate_record
>>> data = load_synthetic(preset="tiny")                        # doctest: +SKIP
>>> rec = generate_record("human", subject=1, pose=3, n_vertices=5000)  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import logging
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from shapebench.datasets import _synthetic_deform as deform_mod
from shapebench.datasets import _synthetic_mesh as mesh_mod
from shapebench.datasets._synthetic_models import MODELS, BodyModel, get_model
from shapebench.datasets.base import Dataset, DatasetError, MeshRecord
from shapebench.geometry.cache import Cache, resolve_cache
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

GENERATOR_VERSION = 1
CLASSES: tuple[str, ...] = tuple(MODELS)

PRESETS: dict[str, dict[str, Any]] = {
    # unit tests: ~1K vertices, same connectivity, seconds
    "tiny": {"classes": ("human", "quadruped"), "n_subjects": 2, "n_poses": 3,
             "n_vertices": 1000, "noise": 0.0, "remesh": False, "seed": 0},
    # CI and the README's main command
    "default": {"classes": ("human", "quadruped"), "n_subjects": 2, "n_poses": 5,
                "n_vertices": 3000, "noise": 0.0, "remesh": True, "seed": 0},
    # training learned descriptors / fuller evaluations
    "medium": {"classes": ("human", "quadruped"), "n_subjects": 5, "n_poses": 10,
               "n_vertices": 5000, "noise": 0.0, "remesh": True, "seed": 0},
}

# Remeshing may not move the surface farther than this fraction of the target edge from
# its input (without it, thin limbs collapse to flat strips at coarse resolutions).
SURFACE_TOLERANCE = 0.2

_STREAM_SUBJECT, _STREAM_POSE, _STREAM_REMESH, _STREAM_NOISE = 1, 2, 3, 4
_NONE = 2**32 - 1          # stands for subject/pose None in seed sequences


# -- seeds ---------------------------------------------------------------------------------
def _rng(seed: int, class_name: str, stream: int, *indices: int | None) -> np.random.Generator:
    """An independent generator per (seed, class, stream, indices)."""
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    entropy = [int(seed), zlib.crc32(class_name.encode()), stream]
    entropy += [_NONE if i is None else int(i) for i in indices]
    return np.random.default_rng(np.random.SeedSequence(entropy))


def _model_digest(model: BodyModel) -> str:
    """Hash of a model's definition (part of every cache key)."""
    text = repr((model.nodes, model.primitives, sorted(model.subject_ranges.items()),
                 model.skin_width, model.grid_spacing))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


# -- template ------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Template:
    """The rest mesh of a class at one resolution.

    Attributes
    ----------
    class_name : str
    shape : Shape
        Its vertices are the template points (rest pose, base proportions).
    mirror : (n_vertices,) int64
        Template point nearest to the left-right mirror image of each template point.
    target_edge : float
        Edge length the remesher aimed at (metres).
    n_requested : int
        The ``n_vertices`` it was made for (the actual count is within ~5%).
    """

    class_name: str
    shape: Shape
    mirror: np.ndarray
    target_edge: float
    n_requested: int


def template(class_name: str = "human", n_vertices: int = 3000,
             cache: Cache | str | bool | None = None) -> Template:
    """The template (rest mesh) of ``class_name`` with about ``n_vertices`` vertices (cached).

    Raises
    ------
    ValueError
        Unknown class or ``n_vertices < 200``.
    """
    model = get_model(class_name)
    n_vertices = int(n_vertices)
    if n_vertices < 200:
        raise ValueError(f"n_vertices must be >= 200, got {n_vertices}")
    arrays = resolve_cache(cache).get_or_compute(
        "synthetic/template", class_name,
        {"n_vertices": n_vertices, "model": _model_digest(model)}, GENERATOR_VERSION,
        lambda: _build_template(model, n_vertices), required=("vertices", "faces", "mirror"))
    shape = Shape(arrays["vertices"], arrays["faces"], name=f"{class_name}_template",
                  source=f"synthetic:{class_name}:template:{n_vertices}")
    mirror = np.asarray(arrays["mirror"], dtype=np.int64)
    mirror.setflags(write=False)
    return Template(class_name, shape, mirror, float(arrays["target_edge"]), n_vertices)


def _check_mesh(vertices: np.ndarray, faces: np.ndarray, what: str) -> None:
    problems = mesh_mod.mesh_defects(vertices, faces)
    if problems:
        raise RuntimeError(f"synthetic {what}: generated mesh is not a closed genus-0 "
                           f"manifold: {'; '.join(problems)}")


def _build_template(model: BodyModel, n_vertices: int) -> dict[str, np.ndarray]:
    """Marching cubes, isotropic remeshing to ``n_vertices``, projection onto the surface.

    The voxel size follows the target edge (0.7 of it, between ``grid_spacing`` and
    three times that) and is refined until marching cubes gives one closed genus-0
    component; the remesher starts from the marching-cubes vertices projected onto the
    exact surface, and the result is projected again.
    """
    start = time.perf_counter()
    cones = deform_mod.model_cones(model)
    fine, coarse = model.grid_spacing, 3.0 * model.grid_spacing
    V, F = mesh_mod.marching_cubes(*mesh_mod.grid_field(cones, coarse), coarse)
    edge = mesh_mod.edge_for_vertex_count(mesh_mod.mesh_area(V, F), n_vertices)
    h = float(np.clip(0.7 * edge, fine, coarse))
    if h < coarse:
        V, F = mesh_mod.marching_cubes(*mesh_mod.grid_field(cones, h), h)
    while h > fine and [p for p in mesh_mod.mesh_defects(V, F) if "degenerate" not in p]:
        h = max(h / 1.4, fine)     # a thin part broke up or merged: finer voxels
        logger.debug("synthetic %s: refining marching cubes to %.4f m", model.name, h)
        V, F = mesh_mod.marching_cubes(*mesh_mod.grid_field(cones, h), h)
    V, F = mesh_mod.largest_component(V, F)
    V = mesh_mod.project_to_surface(V, cones, iterations=2)
    V, F = mesh_mod.isotropic_remesh(V, F, edge, iterations=4,
                                     max_surface_distance=SURFACE_TOLERANCE * edge)
    if abs(V.shape[0] / n_vertices - 1.0) > 0.05:       # correct towards the target count
        edge *= float(np.sqrt(V.shape[0] / n_vertices))
        V, F = mesh_mod.isotropic_remesh(V, F, edge, iterations=3,
                                         max_surface_distance=SURFACE_TOLERANCE * edge)
    V = mesh_mod.project_to_surface(V, cones)
    _check_mesh(V, F, f"{model.name} template")
    mirror = cKDTree(V).query(V * np.array([-1.0, 1.0, 1.0]))[1]
    logger.info("synthetic %s template: %d vertices in %.1f s", model.name, V.shape[0],
                time.perf_counter() - start)
    return {"vertices": V, "faces": F, "mirror": mirror.astype(np.int64),
            "target_edge": np.float64(edge)}


def _retriangulate(model: BodyModel, tmpl: Template,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A triangulation of the rest surface independent of the template's.

    Jitter the template's vertices by up to half an edge (then back onto the surface),
    remesh isotropically to the target edge times 0.95-1.05 (three iterations: every
    vertex moves and most edges are split, collapsed or flipped), project onto the exact
    surface and shuffle the vertex order. The vertices of the result are about as far
    from the template's (0.35 edge on average) as those of an unrelated triangulation.
    """
    cones = deform_mod.model_cones(model)
    edge = tmpl.target_edge
    V = tmpl.shape.vertices + rng.uniform(-edge / 2, edge / 2, size=tmpl.shape.vertices.shape)
    V = mesh_mod.project_to_surface(V, cones, iterations=2)
    final = edge * rng.uniform(0.95, 1.05)
    V, F = mesh_mod.isotropic_remesh(V, tmpl.shape.faces, final, iterations=3,
                                     max_surface_distance=SURFACE_TOLERANCE * final)
    V = mesh_mod.project_to_surface(V, cones)
    _check_mesh(V, F, f"{model.name} remeshed shape")
    perm = rng.permutation(V.shape[0])
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    return V[perm], inverse[F]


# -- subjects, poses and the deformation map ---------------------------------------------
def subject_parameters(class_name: str, subject: int | None, seed: int = 0) -> dict[str, float]:
    """Proportions of a subject: length factors by group, ``"girth:<group>"``, ``"scale"``.

    ``subject=None`` gives the base proportions (every factor 1, an empty dict).
    """
    model = get_model(class_name)
    if subject is None:
        return {}
    return deform_mod.sample_subject(model, _rng(seed, class_name, _STREAM_SUBJECT, subject))


def pose_angles(class_name: str, pose: int | None, seed: int = 0) -> np.ndarray:
    """Joint angles of a pose, ``(n_nodes, 3) float64`` in degrees (``None``: rest pose).

    Row ``j`` holds the angles about node ``j``'s axes (see :mod:`._synthetic_models`);
    the same for every subject.
    """
    model = get_model(class_name)
    if pose is None:
        return np.zeros((len(model.nodes), deform_mod.MAX_AXES))
    return deform_mod.sample_pose(model, _rng(seed, class_name, _STREAM_POSE, pose))


def deform(class_name: str, points: np.ndarray, subject: int | None = None,
           pose: int | None = None, seed: int = 0, angles: np.ndarray | None = None
           ) -> np.ndarray:
    """The smooth map from the rest surface to subject ``subject`` in pose ``pose``.

    Parameters
    ----------
    points : (n, 3) float64
        Points on (or very near) the class's rest surface: template vertices, or the
        vertices of any other triangulation of it.
    angles : (n_nodes, 3) float64, optional
        Precomputed ``pose_angles(class_name, pose, seed)``.

    Returns
    -------
    (n, 3) float64
    """
    model = get_model(class_name)
    points = np.asarray(points, dtype=np.float64)
    weights = deform_mod.skinning_weights(points, model)
    params = subject_parameters(class_name, subject, seed)
    moved = deform_mod.deform_subject(points, weights, model, params)
    if pose is None:
        return moved
    if angles is None:
        angles = pose_angles(class_name, pose, seed)
    node_pos, _ = deform_mod.subject_skeleton(model, params)
    R, t = deform_mod.forward_kinematics(model, node_pos, angles)
    node_weights = weights @ deform_mod.controller_matrix(model)
    return deform_mod.dual_quaternion_skinning(moved, node_weights, R, t)


# -- records -------------------------------------------------------------------------------
def record_name(class_name: str, subject: int | None, pose: int | None) -> str:
    s = "base" if subject is None else f"s{subject}"
    p = "rest" if pose is None else f"p{pose}"
    return f"{class_name}_{s}_{p}"


def generate_record(class_name: str = "human", subject: int | None = 0, pose: int | None = 0,
                    *, n_vertices: int = 3000, seed: int = 0, noise: float = 0.0,
                    remesh: bool = False, cache: Cache | str | bool | None = None) -> MeshRecord:
    """One synthetic shape with its ground truth (cached).

    Parameters
    ----------
    class_name : {"human", "quadruped"}
    subject, pose : int or None
        Indices (``None``: base proportions / rest pose).
    n_vertices : int
        Template resolution (within ~5%).
    seed : int
        Seeds subjects, poses, remeshing and noise (each from its own stream, so e.g.
        the remeshed and plain versions of a shape have the same surface).
    noise : float
        Vertex noise, in units of the shape's mean edge length.
    remesh : bool
        Independent triangulation, ground truth by closest point (module docstring).
    cache : Cache, path, bool or None
        Where generated shapes are kept (``None``: the default cache).

    Returns
    -------
    MeshRecord
        ``template_to_vertex`` and ``symmetric_to_vertex`` index the class template of
        :func:`template` at ``n_vertices``.
    """
    _check_indices(subject, pose, seed, noise)
    store = resolve_cache(cache)
    return _record(template(class_name, n_vertices, cache=store), subject, pose, seed=seed,
                   noise=noise, remesh=remesh, store=store)


def _check_indices(subject: int | None, pose: int | None, seed: int, noise: float) -> None:
    if noise < 0:
        raise ValueError(f"noise must be >= 0, got {noise}")
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    for label, value in (("subject", subject), ("pose", pose)):
        if value is not None and int(value) < 0:
            raise ValueError(f"{label} must be >= 0 or None, got {value}")


def _record(tmpl: Template, subject: int | None, pose: int | None, *, seed: int, noise: float,
            remesh: bool, store: Cache) -> MeshRecord:
    class_name = tmpl.class_name
    model = get_model(class_name)
    _check_indices(subject, pose, seed, noise)
    n_vertices = tmpl.n_requested
    params = {"n_vertices": n_vertices, "subject": subject, "pose": pose, "seed": int(seed),
              "noise": float(noise), "remesh": bool(remesh), "model": _model_digest(model)}
    arrays = store.get_or_compute(
        "synthetic/shape", class_name, params, GENERATOR_VERSION,
        lambda: _build_shape(model, tmpl, subject, pose, int(seed), float(noise), bool(remesh)),
        required=("vertices", "faces", "template_to_vertex", "symmetric_to_vertex"))
    name = record_name(class_name, subject, pose)
    shape = Shape(arrays["vertices"], arrays["faces"], name=name,
                  source=f"synthetic:{name}:seed={seed}:n={n_vertices}"
                         f"{':remeshed' if remesh else ''}{f':noise={noise}' if noise else ''}")
    return MeshRecord(name, shape, arrays["template_to_vertex"], arrays["symmetric_to_vertex"],
                      group=class_name,
                      metadata={"subject": subject, "pose": pose, "class": class_name,
                                "seed": int(seed), "remeshed": bool(remesh),
                                "noise": float(noise)})


def generate_shape(class_name: str = "human", subject: int | None = 0, pose: int | None = 0,
                   **options: Any) -> Shape:
    """The :class:`Shape` of :func:`generate_record` (same options)."""
    return generate_record(class_name, subject, pose, **options).shape


def _build_shape(model: BodyModel, tmpl: Template, subject: int | None, pose: int | None,
                 seed: int, noise: float, remesh: bool) -> dict[str, np.ndarray]:
    cls = model.name
    angles = None if pose is None else pose_angles(cls, pose, seed)
    posed_template = deform(cls, tmpl.shape.vertices, subject, pose, seed, angles)
    if remesh:
        rest, faces = _retriangulate(model, tmpl, _rng(seed, cls, _STREAM_REMESH, subject, pose))
        vertices = deform(cls, rest, subject, pose, seed, angles)
        t2v = cKDTree(vertices).query(posed_template)[1].astype(np.int64)
    else:
        vertices, faces = posed_template, np.asarray(tmpl.shape.faces)
        t2v = np.arange(vertices.shape[0], dtype=np.int64)
    sym = t2v[tmpl.mirror]
    if noise > 0:
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        mean_edge = float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).mean())
        rng = _rng(seed, cls, _STREAM_NOISE, subject, pose)
        vertices = vertices + rng.normal(scale=noise * mean_edge, size=vertices.shape)
    return {"vertices": vertices, "faces": faces, "template_to_vertex": t2v,
            "symmetric_to_vertex": sym}


# -- the dataset ---------------------------------------------------------------------------
def split_indices(n_subjects: int, n_poses: int) -> dict[str, list[tuple[int, int]]]:
    """The ``(subject, pose)`` pairs of each split (rule in the module docstring)."""
    if n_subjects < 1 or n_poses < 1:
        raise ValueError(f"need n_subjects >= 1 and n_poses >= 1, got {n_subjects}, {n_poses}")
    if n_poses == 1:
        n_test, n_val = 1, 0
    elif n_poses == 2:
        n_test, n_val = 1, 0
    else:
        n_test = max(2, round(0.4 * n_poses))
        n_val = round(0.2 * n_poses) if n_poses >= 5 else 0
    test_poses = set(range(n_poses - n_test, n_poses))
    val_poses = set(range(n_poses - n_test - n_val, n_poses - n_test))
    held_out = set(range(n_subjects - max(1, round(0.2 * n_subjects)), n_subjects)) \
        if n_subjects >= 4 else set()
    out: dict[str, list[tuple[int, int]]] = {"train": [], "val": [], "test": []}
    for s in range(n_subjects):
        for p in range(n_poses):
            if p in test_poses or s in held_out:
                out["test"].append((s, p))
            elif p in val_poses:
                out["val"].append((s, p))
            else:
                out["train"].append((s, p))
    return out


def load_synthetic(root: str | None = None, preset: str = "default", *,
                   classes: Sequence[str] | str | None = None, n_subjects: int | None = None,
                   n_poses: int | None = None, n_vertices: int | None = None,
                   noise: float | None = None, remesh: bool | None = None,
                   seed: int | None = None, cache: Cache | str | bool | None = None,
                   jobs: int = 1) -> Dataset:
    """The synthetic dataset (generated on first use, then read from the cache).

    Parameters
    ----------
    root : str, optional
        A cache folder for the generated shapes (used when ``cache`` is not given);
        ``None`` uses the default cache.
    preset : {"tiny", "default", "medium"}
        Base options (``PRESETS``); the keyword arguments below override them.
        ``"tiny"``: 2 classes x 2 subjects x 3 poses, ~1K vertices, template
        connectivity. ``"default"``: 2 x 2 x 5, ~3K vertices, remeshed.
        ``"medium"``: 2 x 5 x 10, ~5K vertices, remeshed.
    classes : sequence of {"human", "quadruped"}
    n_subjects, n_poses, n_vertices, noise, remesh, seed
        See :func:`generate_record`.
    cache : Cache, path, bool or None
    jobs : int
        Worker processes generating the shapes that are not cached yet (the result
        does not depend on it).

    Returns
    -------
    Dataset
        Records ordered by class, subject, pose; splits and test pairs as in the
        module docstring; ``info`` records every option and the generator version.
    """
    if preset not in PRESETS:
        raise DatasetError(f"synthetic: unknown preset {preset!r}; available: {sorted(PRESETS)}")
    opts = dict(PRESETS[preset])
    overrides = {"classes": classes, "n_subjects": n_subjects, "n_poses": n_poses,
                 "n_vertices": n_vertices, "noise": noise, "remesh": remesh, "seed": seed}
    opts.update({k: v for k, v in overrides.items() if v is not None})
    cls_list = (opts["classes"],) if isinstance(opts["classes"], str) else tuple(opts["classes"])
    unknown = [c for c in cls_list if c not in MODELS]
    if unknown or not cls_list:
        raise DatasetError(f"synthetic: unknown classes {unknown}; available: {sorted(MODELS)}")
    opts["classes"] = cls_list
    n_subj, n_pose = int(opts["n_subjects"]), int(opts["n_poses"])
    splits_idx = split_indices(n_subj, n_pose)
    store = resolve_cache(cache if cache is not None else root)
    kwargs = {"seed": int(opts["seed"]), "noise": float(opts["noise"]),
              "remesh": bool(opts["remesh"]), "store": store}

    start = time.perf_counter()
    templates = {c: template(c, int(opts["n_vertices"]), cache=store) for c in cls_list}
    jobs_list = [(templates[c], s, p) for c in cls_list for s in range(n_subj)
                 for p in range(n_pose)]
    records = _generate_all(jobs_list, kwargs, int(jobs))
    logger.info("synthetic dataset (%s): %d shapes in %.1f s", preset, len(records),
                time.perf_counter() - start)

    splits = {name: tuple(record_name(c, s, p) for c in cls_list for s, p in members)
              for name, members in splits_idx.items()}
    test_names = set(splits["test"])
    test = [r for r in records if r.name in test_names]
    test_pairs = tuple((a.name, b.name) for i, a in enumerate(test) for b in test[i + 1:]
                       if a.group == b.group)
    info = {"generator_version": GENERATOR_VERSION, "preset": preset,
            **{k: (list(v) if isinstance(v, tuple) else v) for k, v in opts.items()},
            "template_vertices": {c: t.shape.n_vertices for c, t in templates.items()},
            "splits_rule": "test: last poses (and last subjects when >= 4); val: poses before"}
    return Dataset(name="synthetic", records=tuple(records), splits=splits,
                   test_pairs=test_pairs, root="synthetic", info=info)


def _record_job(job: tuple[Template, int, int], kwargs: dict[str, Any]) -> MeshRecord:
    tmpl, s, p = job
    return _record(tmpl, s, p, **kwargs)


def _generate_all(jobs: list[tuple[Template, int, int]], kwargs: dict[str, Any],
                  n_workers: int) -> list[MeshRecord]:
    """Records of every ``(template, subject, pose)``, in order, with a progress bar."""
    from shapebench.geometry.bars import bar

    options = dict(total=len(jobs), desc="synthetic shapes", leave=False)
    if n_workers <= 1 or len(jobs) <= 1:
        return [_record_job(job, kwargs) for job in bar(jobs, **options)]
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial

    with ProcessPoolExecutor(max_workers=n_workers) as pool:
        return list(bar(pool.map(partial(_record_job, kwargs=kwargs), jobs), **options))
