"""What every dataset yields: shapes with ground truth against a common template.

Ground truth is expressed against a shared index space of "template points". Each
shape carries ``template_to_vertex``, ``(n_template,) int64``: the vertex of this shape
that template point ``k`` lands on, or ``-1`` where the shape has none. For a pair
``(A, B)`` the ground-truth correspondences are ``A.template_to_vertex[k] <->
B.template_to_vertex[k]`` for every ``k`` present in both (:func:`ground_truth_pairs`, on
plain arrays :func:`template_pairs`).

``symmetric_to_vertex`` (optional) is the same array for the left-right mirrored
template: ``A[k] <-> B_sym[k]`` is the symmetric-flipped ground truth, used by
symmetry-aware evaluation.

Which template a shape's rows index is its ``template``: shapes with the same template
have ground truth between them, whatever their ``group`` (class). By default the
template is the group (TOSCA classes each have their own); a release whose ``.vts``
rows index one template shared by several classes (TOSCA non-isometric: gorilla, man,
woman) gives all its shapes one template, so cross-class pairs have ground truth.

Some releases give ground truth between shapes of *different* templates: DT4D-H's
inter-class files map one class template's points to another's, and SHREC'19_r's
``.map`` files (each shape its own template, the identity) map one shape's vertices to
another's. A :class:`Dataset` holds these as ``template_links``: ``(template A, template
B) -> (n, 2) int64`` rows ``(point of A, point of B)``; :meth:`Dataset.ground_truth` reads
them, :func:`ground_truth_pairs` takes one as ``link``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)


class DatasetError(ValueError):
    """Bad dataset files (the message names the file and the problem)."""


@dataclass(frozen=True, eq=False)
class MeshRecord:
    """One shape of a dataset with its ground truth.

    Attributes
    ----------
    name : str
        Unique within the dataset (e.g. ``"tr_reg_012"``).
    shape : Shape
    template_to_vertex : (n_template,) int64
        Vertex index (0-based) of each template point, ``-1`` where absent.
    symmetric_to_vertex : (n_template,) int64 or None
        Same for the left-right flipped template.
    group : str
        The shape's class (TOSCA classes; a single group for FAUST): splits and
        per-class figures use it.
    metadata : dict
        ``subject``, ``pose``, ``class`` and anything else the loader knows.
    template : str
        Which template ``template_to_vertex`` indexes (default: ``group``). Shapes share
        ground truth exactly when they share a template.
    """

    name: str
    shape: Shape
    template_to_vertex: np.ndarray
    symmetric_to_vertex: np.ndarray | None = None
    group: str = "all"
    metadata: Mapping[str, Any] = field(default_factory=dict)
    template: str | None = None

    def __post_init__(self) -> None:
        if self.template is None:
            object.__setattr__(self, "template", self.group)
        n = self.shape.n_vertices
        for attr in ("template_to_vertex", "symmetric_to_vertex"):
            value = getattr(self, attr)
            if value is None:
                continue
            array = np.array(value, dtype=np.int64, copy=True)
            if array.ndim != 1:
                raise DatasetError(f"{self.name}: {attr} must be 1-D, got shape {array.shape}")
            if array.size and (array.min() < -1 or array.max() >= n):
                raise DatasetError(f"{self.name}: {attr} holds indices outside [-1, {n}) "
                                   f"(the shape has {n} vertices)")
            array.setflags(write=False)
            object.__setattr__(self, attr, array)
        if (self.symmetric_to_vertex is not None
                and self.symmetric_to_vertex.shape != self.template_to_vertex.shape):
            raise DatasetError(f"{self.name}: symmetric_to_vertex has "
                               f"{self.symmetric_to_vertex.size} entries, template_to_vertex "
                               f"{self.template_to_vertex.size}")
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def n_template(self) -> int:
        """Size of the template index space."""
        return int(self.template_to_vertex.size)


def template_pairs(*template_maps: np.ndarray) -> np.ndarray:
    """Vertex tuples of the template points present (index ``>= 0``) in every map.

    The one place where ground-truth correspondences are read off template maps
    (``template_to_vertex`` arrays, ``-1`` where a shape lacks the point).

    Parameters
    ----------
    *template_maps : (n_template,) int arrays, at least one, all the same size

    Returns
    -------
    (n_pairs, len(template_maps)) int64
        Column ``m`` indexes the vertices of map ``m``'s shape, rows in template order.
    """
    if not template_maps:
        raise ValueError("template_pairs needs at least one template map")
    maps = [np.asarray(m, dtype=np.int64).ravel() for m in template_maps]
    if len({m.size for m in maps}) != 1:
        raise ValueError(f"template maps of different sizes: {[m.size for m in maps]}")
    ok = np.logical_and.reduce([m >= 0 for m in maps])
    return np.stack([m[ok] for m in maps], axis=1)


def describe_names(names: Sequence[str], limit: int = 6) -> str:
    """``"20 shapes: mesh052, mesh053, ... mesh071"`` (or ``"no shapes"``)."""
    names = list(names)
    if not names:
        return "no shapes"
    if len(names) <= limit:
        return f"{len(names)} shapes: {', '.join(names)}"
    return f"{len(names)} shapes: {', '.join(names[:limit - 1])}, ... {names[-1]}"


def ground_truth_pairs(a: MeshRecord, b: MeshRecord, symmetric: bool = False,
                       link: np.ndarray | None = None) -> np.ndarray:
    """Ground-truth vertex pairs between two records.

    Parameters
    ----------
    a, b : MeshRecord
    symmetric : bool
        Use ``b.symmetric_to_vertex`` (the left-right flipped ground truth).
    link : (n, 2) int array, optional
        Rows ``(point of a's template, point of b's template)`` joining two different
        templates (:attr:`Dataset.template_links`); then the pairs are
        ``(a.template_to_vertex[i], b.template_to_vertex[j])`` for each row ``(i, j)``
        where both are present, in row order.

    Returns
    -------
    (n_pairs, 2) int64
        Column 0 indexes ``a``'s vertices, column 1 ``b``'s.

    Raises
    ------
    DatasetError
        When the two shapes share no ground truth (different templates, no link).
    """
    if link is not None and a.template != b.template:
        if symmetric:
            raise DatasetError(f"{a.name} -> {b.name}: a cross-template link has no symmetric "
                               "ground truth")
        return linked_pairs(a.template_to_vertex, b.template_to_vertex, link)
    if a.template != b.template:
        what = (f"{a.name} ({a.group}) and {b.name} ({b.group}) belong to different classes"
                if a.group != b.group else f"{a.name} and {b.name}")
        raise DatasetError(f"{what} and share no ground truth: their .vts rows index different "
                           f"templates ({a.template!r} vs {b.template!r})")
    tb = b.symmetric_to_vertex if symmetric else b.template_to_vertex
    if tb is None:
        raise DatasetError(f"{b.name} has no symmetric ground truth")
    if a.template_to_vertex.shape != tb.shape:
        raise DatasetError(f"{a.name} and {b.name} have templates of different sizes "
                           f"({a.template_to_vertex.size} vs {tb.size})")
    return template_pairs(a.template_to_vertex, tb)


def linked_pairs(map_a: np.ndarray, map_b: np.ndarray, link: np.ndarray) -> np.ndarray:
    """Vertex pairs ``(map_a[i], map_b[j])`` of the link rows ``(i, j)`` present in both.

    Returns
    -------
    (n_pairs, 2) int64, in link-row order.
    """
    link = np.asarray(link, dtype=np.int64).reshape(-1, 2)
    map_a, map_b = np.asarray(map_a, dtype=np.int64), np.asarray(map_b, dtype=np.int64)
    ok = ((link[:, 0] >= 0) & (link[:, 0] < map_a.size)
          & (link[:, 1] >= 0) & (link[:, 1] < map_b.size))
    va, vb = map_a[link[ok, 0]], map_b[link[ok, 1]]
    keep = (va >= 0) & (vb >= 0)
    return np.stack([va[keep], vb[keep]], axis=1)


#: Which pairs of shapes a dataset scores (:attr:`Dataset.pair_scope`).
PAIR_SCOPES = ("template", "linked")

#: ``Dataset.pairs`` modes that apply a named protocol's pair rule
#: (:data:`shapebench.evaluation.protocols.PAIR_RULES`) to the shapes of a split.
RULE_MODES = ("ordered", "ordered_with_self")


@dataclass(frozen=True, eq=False)
class Dataset:
    """A named collection of :class:`MeshRecord` with splits and evaluation pairs.

    Attributes
    ----------
    name : str
    records : tuple of MeshRecord
    splits : mapping of split name -> tuple of record names
        At least ``"train"``, ``"val"`` (may be empty) and ``"test"``; other named
        splits (``"ren_train"`` ...) may be present.
    test_pairs : tuple of (str, str)
        The published evaluation pairs, where the release lists them in files (SGA18's
        ``test_pairs.txt``, SHREC'19_r's ``.map`` files, TOPKIDS, DT4D-H inter-class);
        else empty: the benchmark's pairs are a rule over its test shapes
        (:attr:`test_shapes`, in order), which :meth:`pairs` applies by name
        (``mode="ordered_with_self"``, ``"unordered"`` ...). Every pair must name known
        shapes of one template, or of two templates joined by a ``template_links`` entry.
    root : str
        Where the files came from (``"synthetic"`` for generated data).
    info : dict
        Loader parameters (index base, preprocessing, seed ...), recorded with results.
    template_links : mapping (template A, template B) -> (n, 2) int64
        Ground truth between shapes of two different templates (module docstring):
        rows ``(point of A, point of B)``, one direction (``A -> B``).
    pair_scope : {"template", "linked"}
        Which pairs the benchmark scores, and so which pairs :meth:`pairs` forms from a
        split: ``"template"`` (default) pairs of shapes sharing a template;
        ``"linked"`` pairs joined by a ``template_links`` entry (DT4D-H inter-class,
        SHREC'19_r, TOPKIDS), in the link's direction.
    """

    name: str
    records: tuple[MeshRecord, ...]
    splits: Mapping[str, tuple[str, ...]]
    test_pairs: tuple[tuple[str, str], ...] = ()
    root: str = ""
    info: Mapping[str, Any] = field(default_factory=dict)
    template_links: Mapping[tuple[str, str], np.ndarray] = field(default_factory=dict)
    pair_scope: str = "template"
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        records = tuple(self.records)
        object.__setattr__(self, "records", records)
        index: dict[str, int] = {}
        for i, record in enumerate(records):
            if record.name in index:
                raise DatasetError(f"dataset {self.name}: duplicate shape name {record.name!r}")
            index[record.name] = i
        object.__setattr__(self, "_index", index)
        splits = {split: tuple(members) for split, members in self.splits.items()}
        for split, members in splits.items():
            unknown = [m for m in members if m not in index]
            if unknown:
                raise DatasetError(f"dataset {self.name}: split {split!r} names unknown shapes "
                                   f"{unknown[:5]}")
        object.__setattr__(self, "splits", splits)
        if self.pair_scope not in PAIR_SCOPES:
            raise ValueError(f"dataset {self.name}: pair_scope must be one of {PAIR_SCOPES}, "
                             f"got {self.pair_scope!r}")
        links = {}
        for (ta, tb), link in self.template_links.items():
            array = np.array(link, dtype=np.int64, copy=True)
            if array.ndim != 2 or array.shape[1] != 2:
                raise DatasetError(f"dataset {self.name}: template link {ta} -> {tb} must be "
                                   f"(n, 2), got shape {array.shape}")
            array.setflags(write=False)
            links[(str(ta), str(tb))] = array
        object.__setattr__(self, "template_links", links)
        pairs = tuple((str(a), str(b)) for a, b in self.test_pairs)
        for a, b in pairs:
            for name in (a, b):
                if name not in index:
                    raise DatasetError(f"dataset {self.name}: test pair ({a}, {b}) names "
                                       f"unknown shape {name!r}")
            ra, rb = records[index[a]], records[index[b]]
            if ra.template != rb.template and (ra.template, rb.template) not in links:
                crosses = (f"crosses classes ({ra.group} vs {rb.group})" if ra.group != rb.group
                           else "crosses templates")
                raise DatasetError(f"dataset {self.name}: test pair ({a}, {b}) {crosses} that "
                                   f"share no ground truth: their .vts rows index different "
                                   f"templates ({ra.template!r} vs {rb.template!r}); a "
                                   "cross-class pair needs rows indexing one shared template")
        object.__setattr__(self, "test_pairs", pairs)
        object.__setattr__(self, "info", dict(self.info))

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[MeshRecord]:
        return iter(self.records)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> MeshRecord:
        try:
            return self.records[self._index[name]]
        except KeyError:
            raise KeyError(f"dataset {self.name} has no shape {name!r}") from None

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.records]

    def _names_by(self, attribute: str) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for record in self.records:
            out.setdefault(getattr(record, attribute), []).append(record.name)
        return out

    @property
    def templates(self) -> dict[str, list[str]]:
        """Template -> names of the shapes indexing it, in record order."""
        return self._names_by("template")

    @property
    def groups(self) -> dict[str, list[str]]:
        """Group (class) -> names of its shapes, in record order."""
        return self._names_by("group")

    def split(self, name: str, allow_empty: bool = False) -> list[MeshRecord]:
        """Records of a named split, in order.

        Raises
        ------
        KeyError
            No such split.
        DatasetError
            The split is empty (unless ``allow_empty``): the message names the split,
            the split scheme that made it and the shapes the dataset has.
        """
        if name not in self.splits:
            raise KeyError(f"dataset {self.name} has no split {name!r}; "
                           f"available: {sorted(self.splits)}")
        if not self.splits[name] and not allow_empty:
            raise self.empty_split_error(name)
        return [self[n] for n in self.splits[name]]

    def empty_splits(self) -> list[str]:
        """Names of the splits that hold no shape."""
        return [name for name, members in self.splits.items() if not members]

    def empty_split_error(self, name: str) -> DatasetError:
        scheme = self.info.get("split")
        made_by = f" (made by split={scheme!r})" if isinstance(scheme, str) else ""
        filled = [f"{s} {len(m)}" for s, m in self.splits.items() if m]
        return DatasetError(f"dataset {self.name}: split {name!r}{made_by} is empty; the "
                            f"dataset has {describe_names(self.names)} (splits: "
                            f"{', '.join(filled) or 'all empty'}). Choose another split "
                            "scheme, or name the splits (a mesh_dirs mapping or splits lists)")

    @property
    def test_shapes(self) -> list[str]:
        """Names of the ``test`` split in their published order (the order the field's
        pair rules, ``itertools.product`` / ``combinations`` over indices, run over)."""
        return list(self.splits.get("test", ()))

    def link(self, a: str, b: str) -> np.ndarray | None:
        """The ``template_links`` entry joining shape ``a``'s template to ``b``'s, if any."""
        ta, tb = self[a].template, self[b].template
        return None if ta == tb else self.template_links.get((ta, tb))

    def has_ground_truth(self, a: str, b: str) -> bool:
        """Whether ``(a, b)`` has ground truth: one template, or a template link."""
        return self[a].template == self[b].template or self.link(a, b) is not None

    def _in_scope(self, a: MeshRecord, b: MeshRecord) -> bool:
        if self.pair_scope == "linked":
            return a.template != b.template and (a.template, b.template) in self.template_links
        return a.template == b.template

    def all_pairs(self, split: str = "test") -> list[tuple[str, str]]:
        """Every ordered pair ``(a, b)``, ``a != b``, of a split that the dataset scores:
        shapes sharing a template (``pair_scope="template"``), or joined by a template
        link in its direction (``"linked"``)."""
        members = self.split(split)
        return [(a.name, b.name) for a in members for b in members
                if a.name != b.name and self._in_scope(a, b)]

    def pairs(self, split: str = "test", mode: str = "published", n: int | None = None,
              seed: int = 0) -> list[tuple[str, str]]:
        """Evaluation pairs.

        Parameters
        ----------
        split : str
            Split whose shapes are paired by ``"all"``, ``"sampled"`` and ``"unordered"``
            (and by ``"published"`` when the dataset has no published pairs).
        mode : {"published", "all", "sampled", "unordered", "ordered", "ordered_with_self"}
            ``"published"``: the dataset's :attr:`test_pairs` (whatever ``split`` is),
            or :meth:`all_pairs` of ``split`` when it has none. ``"all"``:
            :meth:`all_pairs` of ``split``. ``"sampled"``: ``n`` of those, drawn with
            ``seed`` (``n`` required). ``"unordered"``: each pair of shapes once, ``(a,
            b)`` with ``a`` before ``b`` in the split (half of ``"all"``; for symmetric
            measures such as descriptor CMC, where ``b -> a`` repeats ``a -> b``; a
            linked pair keeps its link's direction). The names of the protocols' pair
            rules (:data:`shapebench.evaluation.protocols.PAIR_RULES`) work too: ``"ordered"`` is
            ``"all"``; ``"ordered_with_self"`` is every ordered pair of the split's shapes
            in split order, ``(a, a)`` included (``itertools.product(range(n),
            repeat=2)``: 400 pairs on FAUST_r's 20 test shapes), kept where in scope.
        n : int, optional
            Keep at most ``n`` pairs, drawn without replacement with ``seed`` and
            returned in their original order (any mode).
        seed : int

        Returns
        -------
        list of (str, str)
        """
        if split not in self.splits:  # a typo is an error in every mode, "published" too
            raise KeyError(f"dataset {self.name} has no split {split!r}; "
                           f"available: {sorted(self.splits)}")
        if mode == "published":
            pairs = list(self.test_pairs) if self.test_pairs else self.all_pairs(split)
            if self.test_pairs:
                self._warn_if_published_pairs_train(split)
        elif mode in ("all", "ordered"):
            pairs = self.all_pairs(split)
        elif mode == "ordered_with_self":
            members = self.split(split)
            pairs = [(a.name, b.name) for a in members for b in members
                     if a.name == b.name or self._in_scope(a, b)]
        elif mode == "sampled":
            if n is None:
                raise ValueError("mode='sampled' needs n")
            pairs = self.all_pairs(split)
        elif mode == "unordered":
            order = {r.name: i for i, r in enumerate(self.split(split))}
            ordered = self.all_pairs(split)
            present = set(ordered)
            pairs = [(a, b) for a, b in ordered
                     if order[a] < order[b] or (b, a) not in present]
        else:
            raise ValueError(f"unknown pair mode {mode!r}; use 'published', 'all', 'sampled', "
                             "'unordered', 'ordered' or 'ordered_with_self'")
        if n is not None and n < len(pairs):
            rng = np.random.default_rng(seed)
            keep = np.sort(rng.choice(len(pairs), size=n, replace=False))
            pairs = [pairs[i] for i in keep]
        return pairs

    def _warn_if_published_pairs_train(self, split: str) -> None:
        """Published pairs ignore the split scheme: say so when they touch training shapes."""
        train = set(self.splits.get("train", ()))
        used = {name for pair in self.test_pairs for name in pair}
        overlap = used & train
        if overlap and split != "train":
            logger.warning("dataset %s: the published pairs involve %d shapes of the 'train' "
                           "split (e.g. %s); for a learned method evaluate with mode='all' on "
                           "split %r instead", self.name, len(overlap), sorted(overlap)[0], split)

    def ground_truth(self, a: str, b: str, symmetric: bool = False) -> np.ndarray:
        """:func:`ground_truth_pairs` of two shapes named ``a`` and ``b`` (through their
        template link where their templates differ)."""
        return ground_truth_pairs(self[a], self[b], symmetric=symmetric, link=self.link(a, b))

    def shapes(self, split: str) -> Sequence[Shape]:
        return [r.shape for r in self.split(split)]

    def correspondences(self, split: str) -> Sequence[np.ndarray]:
        """``template_to_vertex`` of each record of a split (the input to ``fit``)."""
        return [r.template_to_vertex for r in self.split(split)]

    def summary(self) -> dict[str, Any]:
        """Counts for display: shapes, vertices, groups, splits and pairs."""
        n_vertices = [r.shape.n_vertices for r in self.records]
        return {
            "name": self.name,
            "root": self.root,
            "shapes": len(self.records),
            "vertices": (min(n_vertices), max(n_vertices)) if n_vertices else (0, 0),
            "template_points": sorted({r.n_template for r in self.records}),
            "symmetric": sum(r.symmetric_to_vertex is not None for r in self.records),
            "groups": {g: len(m) for g, m in self.groups.items()},
            "templates": {t: len(m) for t, m in self.templates.items()},
            "splits": {s: len(m) for s, m in self.splits.items()},
            "test_pairs": len(self.test_pairs),
            "template_links": len(self.template_links),
            "pair_scope": self.pair_scope,
            "info": dict(self.info),
        }


def global_template_correspondences(records: Sequence[MeshRecord]) -> list[np.ndarray]:
    """``template_to_vertex`` of each record in one template space shared by all groups.

    Templates (one per class in TOSCA) may differ in size. Learned descriptors are
    fitted on shapes of several templates at once, so the templates are concatenated:
    template ``t`` occupies its own block of indices and every shape holds ``-1``
    outside its template's block. Then "``A[k] <-> B[k]`` for the ``k`` present in
    both" still holds, and shapes of different templates share no ``k``.

    Returns
    -------
    list of (n_global_template,) int64, one per record, in order.
    """
    sizes: dict[str, int] = {}
    for record in records:
        size = record.template_to_vertex.size
        if sizes.setdefault(record.template, size) != size:
            raise DatasetError(f"template {record.template!r} is indexed by files of different "
                               f"sizes ({sizes[record.template]} and {size}, at {record.name})")
    offsets, total = {}, 0
    for group in sorted(sizes):
        offsets[group] = total
        total += sizes[group]
    out = []
    for record in records:
        full = np.full(total, -1, dtype=np.int64)
        start = offsets[record.template]
        full[start:start + record.template_to_vertex.size] = record.template_to_vertex
        out.append(full)
    return out
