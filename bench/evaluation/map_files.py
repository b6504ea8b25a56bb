"""Point maps from files: another codebase's output, scored like the harness's own.

One file per pair in a folder, named ``SOURCE-TARGET.EXT`` (the dataset's shape names):

``txt``
    one integer a line; row ``i`` is the vertex of TARGET matched to vertex ``i`` of
    SOURCE (``n_source`` rows).
``npy``
    the same as a 1-D integer array (what ``shapebench run --export-maps`` writes).
``mat``
    a MATLAB file (``scipy.io.loadmat``) holding that array under ``mat_key`` (default
    ``p2p``; AttentiveFMaps writes ``pmap10_ref``).
``fmap``
    a functional map ``C`` ``(k_source, k_target)`` (``.npy``, ``.txt`` or ``.mat`` under
    ``mat_key``), the pull-back of the point map SOURCE -> TARGET in the Laplace-Beltrami
    eigenbases: a function ``g = Phi_T b`` on TARGET goes to ``g o T ~= Phi_S C b`` on
    SOURCE (:mod:`shapebench.matching.fmap`'s convention). ``Phi`` are the first ``k``
    columns of ``spectra/NAME.npy`` ``(n_vertices, >= k)`` when a ``spectra`` folder is
    given (the basis ``C`` was computed in), else of the harness's own spectrum
    (:func:`shapebench.geometry.spectrum.compute_spectrum`: cotangent Laplacian, lumped
    mass, ``Phi^T M Phi = I``, eigenvalues ascending; eigenvectors are defined up to sign,
    so a ``C`` from another code is meaningful only with its own spectra). The point map
    is :func:`shapebench.matching.zoomout.pointmap_from_fmap` (each source vertex to the
    target vertex whose ``Phi_T[y] C^T`` is nearest to ``Phi_S[x]``).

A shape name with ``/`` (DT4D-H's ``CLASS/SHAPE``) is written with ``__`` in its
place: the map ``crypto/c1 -> mousey/m2`` is the file ``crypto__c1-mousey__m2.npy``
(:func:`pair_stem`; one flat folder, the same in ``--export-maps`` output and in what
``shapebench score`` reads). A file name is read back against the dataset's names, so a
name may hold ``-`` too; two shape names that differ only by ``/`` against ``__`` would
share a file name.

Options: ``index_base = 1`` for 1-based files (MATLAB, ULRSSM's ``p2p + 1``);
``direction = "reverse"`` when the file ``A-B`` holds, for each vertex of ``B``, the
matched vertex of ``A`` (ULRSSM's ``p2p``, AttentiveFMaps' ``pmap10``): it is then read
as the map ``B -> A``. ``format = "auto"`` picks ``.npy``, ``.txt`` or ``.mat`` by the
file found. Every problem is a ``MapFileError`` naming the file: a missing file, a
wrong number of rows, an index out of range, a non-integer entry.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.core.paths import file_sha256
from shapebench.evaluation.methods import Method, MethodInfo

logger = logging.getLogger(__name__)

MAP_FORMATS = ("auto", "txt", "npy", "mat", "fmap")
NAME_SEPARATOR = "__"  # a "/" of a shape name, in a file name (:func:`file_name`)
DIRECTIONS = ("forward", "reverse")
_EXTENSIONS = (".npy", ".txt", ".mat")


class MapFileError(ValueError):
    """A map file is missing or malformed (the message names the file)."""


def file_name(name: str) -> str:
    """A shape name as it appears in a map file's name: ``"/"`` written ``"__"``
    (DT4D-H's ``CLASS/SHAPE`` names: ``crypto/c1`` -> ``crypto__c1``)."""
    return name.replace("/", NAME_SEPARATOR)


def map_extensions() -> tuple[str, ...]:
    """The suffixes of map files (``.npy``, ``.txt``, ``.mat``)."""
    return _EXTENSIONS


def pair_stem(source: str, target: str) -> str:
    """The file name, less its extension, of the map ``source -> target``: ``SOURCE-TARGET``
    with each name through :func:`file_name`."""
    return f"{file_name(source)}-{file_name(target)}"


def map_file(folder: Path, source: str, target: str, fmt: str = "auto",
             direction: str = "forward") -> Path:
    """The file holding the map ``source -> target`` (``MapFileError`` when there is none)."""
    stem = pair_stem(source, target) if direction == "forward" else pair_stem(target, source)
    candidates = [folder / f"{stem}{ext}" for ext in _EXTENSIONS
                  if fmt in ("auto", "fmap") or ext == f".{fmt}"]
    for path in candidates:
        if path.is_file():
            return path
    looked = ", ".join(p.name for p in candidates)
    raise MapFileError(f"{folder}: no map for the pair {source} -> {target} (looked for {looked})")


def npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """``(shape, dtype)`` that a ``.npy`` file's header declares, read without its data."""
    with open(path, "rb") as handle:
        version = np.lib.format.read_magic(handle)
        read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read(handle)
    return tuple(int(n) for n in shape), dtype


def check_npy_rows(path: Path, n_rows: int) -> None:
    """Refuse a ``.npy`` point map whose header declares anything but ``n_rows`` values in
    one column, before any array is allocated (``MapFileError`` naming the file)."""
    try:
        shape, _ = npy_header(path)
    except (OSError, ValueError) as exc:
        raise MapFileError(f"{path}: unreadable .npy header ({exc})") from exc
    if shape not in ((n_rows,), (n_rows, 1), (1, n_rows)):
        raise MapFileError(f"{path}: its header declares an array of shape {shape}, expected "
                           f"({n_rows},) (one row per vertex of the shape the map starts "
                           "from); not read")


def _read_array(path: Path, mat_key: str, n_rows: int | None = None) -> np.ndarray:
    try:
        if path.suffix == ".npy":
            if n_rows is not None:
                check_npy_rows(path, n_rows)
            return np.load(path, allow_pickle=False)
        if path.suffix == ".mat":
            import scipy.io

            data = scipy.io.loadmat(path)
            if mat_key not in data:
                keys = sorted(k for k in data if not k.startswith("__"))
                raise MapFileError(f"{path}: no array {mat_key!r} (it holds {keys}); set mat_key")
            return np.asarray(data[mat_key])
        rows = []
        for number, line in enumerate(path.read_text().splitlines(), 1):
            text = line.strip()
            if not text:
                raise MapFileError(f"{path}: line {number} is empty")
            try:
                rows.append([float(v) for v in text.split()])
            except ValueError:
                raise MapFileError(f"{path}: line {number} is not numbers: {text[:40]!r}") from None
        return np.array(rows) if rows and len(rows[0]) > 1 else np.array([r[0] for r in rows])
    except MapFileError:
        raise
    except (OSError, ValueError) as exc:
        raise MapFileError(f"{path}: unreadable ({exc})") from exc


def read_point_map(path: Path, n_rows: int, n_values: int, index_base: int = 0,
                   mat_key: str = "p2p") -> np.ndarray:
    """A point-map file as ``(n_rows,) int64`` 0-based indices in ``[0, n_values)``."""
    array = np.asarray(_read_array(path, mat_key, n_rows))
    if array.ndim == 2 and 1 in array.shape:
        array = array.reshape(-1)
    if array.ndim != 1:
        raise MapFileError(f"{path}: a point map is one column, got an array of shape "
                           f"{array.shape}")
    if array.size and not (np.issubdtype(array.dtype, np.integer)
                           or np.all(np.mod(array, 1) == 0)):
        raise MapFileError(f"{path}: a point map holds vertex indices; found non-integers")
    array = array.astype(np.int64) - int(index_base)
    if array.size != n_rows:
        raise MapFileError(f"{path}: {array.size} rows, expected {n_rows} (one per vertex of "
                           "the shape the map starts from)")
    bad = (array < 0) | (array >= n_values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MapFileError(f"{path}: row {i + 1} holds {array[i] + index_base}, outside "
                           f"[{index_base}, {n_values + index_base - 1}] ({index_base}-based "
                           f"indices of a shape of {n_values} vertices; {int(bad.sum())} such "
                           "rows)")
    return array


def _basis(shape, k: int, spectra: Path | None, path: Path) -> np.ndarray:
    if spectra is not None:
        file = spectra / f"{shape.name}.npy"
        if not file.is_file():
            raise MapFileError(f"{path}: the functional map's spectra {file} are missing")
        evecs = np.load(file, allow_pickle=False)
        if evecs.ndim != 2 or evecs.shape[0] != shape.n_vertices:
            raise MapFileError(f"{file}: eigenvectors must be (n_vertices={shape.n_vertices}, "
                               f"k), got {evecs.shape}")
    else:
        from shapebench.geometry.spectrum import compute_spectrum

        evecs = compute_spectrum(shape).evecs
    if evecs.shape[1] < k:
        raise MapFileError(f"{path}: the map needs {k} eigenvectors of {shape.name}, "
                           f"{evecs.shape[1]} available")
    return np.asarray(evecs[:, :k])


def read_map(folder: Path, source, target, fmt: str = "auto", index_base: int = 0,
             direction: str = "forward", mat_key: str = "p2p",
             spectra: Path | None = None) -> np.ndarray:
    """The map ``source -> target`` (two shapes) read from ``folder``: ``(n_source,) int64``."""
    path = map_file(folder, source.name, target.name, fmt, direction)
    if fmt == "fmap":
        from shapebench.matching.zoomout import pointmap_from_fmap

        C = np.asarray(_read_array(path, mat_key), dtype=np.float64)
        if C.ndim != 2:
            raise MapFileError(f"{path}: a functional map is a 2-D array, got shape {C.shape}")
        phi_s = _basis(source, C.shape[0], spectra, path)
        phi_t = _basis(target, C.shape[1], spectra, path)
        return pointmap_from_fmap(C, phi_s, phi_t).astype(np.int64)
    # forward: the file SOURCE-TARGET; reverse: the file TARGET-SOURCE, which holds a vertex of
    # TARGET for each vertex of SOURCE: the same map either way
    return read_point_map(path, source.n_vertices, target.n_vertices, index_base, mat_key)


def pair_of_file(path: Path, names: set[str]) -> tuple[str, str] | None:
    """``(A, B)`` for a file ``A-B.ext`` whose halves are both shape names (as
    :func:`file_name` writes them), else ``None``."""
    stem = path.stem
    by_file = {file_name(name): name for name in names}
    for i, char in enumerate(stem):
        if char == "-" and stem[:i] in by_file and stem[i + 1:] in by_file:
            return by_file[stem[:i]], by_file[stem[i + 1:]]
    return None


class MapFiles(Method):
    """The ``maps`` method: point maps read from a folder of files (module docstring).

    Parameters
    ----------
    folder : str
        The folder of ``SOURCE-TARGET.EXT`` files (``/`` of a name written ``__``).
    format : {"auto", "txt", "npy", "mat", "fmap"}
    index_base : {0, 1}
    direction : {"forward", "reverse"}
        ``"reverse"``: the file ``A-B`` holds the map ``B -> A``.
    mat_key : str
        The array of a ``.mat`` file.
    spectra : str, optional
        ``fmap`` only: the folder of ``NAME.npy`` eigenvectors the maps refer to.
    """

    info = MethodInfo("maps", summary="point maps read from files (another codebase's output)",
                      reference="shapebench.evaluation.map_files", version="1")

    @classmethod
    def conformance_fixture(cls, folder: Path, shapes: list) -> dict[str, Any]:
        """What the method suite needs to run this method: a folder holding each shape's
        identity map ``NAME-NAME.npy`` (the suite matches a shape to itself), and the
        parameters that read it."""
        folder.mkdir(parents=True, exist_ok=True)
        for shape in shapes:
            np.save(folder / f"{pair_stem(shape.name, shape.name)}.npy",
                    np.arange(shape.n_vertices, dtype=np.int64))
        return {"folder": str(folder), "format": "npy"}

    def __init__(self, folder: str = "", format: str = "auto", index_base: int = 0,
                 direction: str = "forward", mat_key: str = "p2p",
                 spectra: str | None = None) -> None:
        self.folder = folder
        self.format = format
        self.index_base = index_base
        self.direction = direction
        self.mat_key = mat_key
        self.spectra = spectra

    @classmethod
    def content_digest(cls, params: dict) -> str:
        """sha1 over the names and bytes of the folder's map files (and of the ``spectra``
        folder's ``.npy`` files): it enters the cell id (:func:`shapebench.run.plan.make_plan`),
        so a changed, added or removed map file makes a new cell, never a stale one. Sizes
        and modification times are not enough (a file rewritten in the same second with
        the same length); a missing folder hashes as ``"missing"`` (``fit`` names it)."""
        digest = hashlib.sha1()
        for key in ("folder", "spectra"):
            if not params.get(key):
                continue
            folder = Path(str(params[key])).expanduser()
            digest.update(f"{key}\0".encode())
            if not folder.is_dir():
                digest.update(b"missing\0")
                continue
            for path in sorted(folder.iterdir()):
                if (path.is_file() and path.suffix in _EXTENSIONS
                        and not path.name.startswith(".")):
                    digest.update(f"{path.name}\0{file_sha256(path)}\0".encode())
        return digest.hexdigest()[:16]

    def _check(self) -> Path:
        if self.format not in MAP_FORMATS:
            raise ValueError(f"maps: format must be one of {MAP_FORMATS}, got {self.format!r}")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"maps: direction must be one of {DIRECTIONS}, got "
                             f"{self.direction!r}")
        if self.index_base not in (0, 1):
            raise ValueError(f"maps: index_base must be 0 or 1, got {self.index_base!r}")
        folder = Path(self.folder).expanduser()
        if not folder.is_dir():
            raise MapFileError(f"maps: folder {folder} not found")
        return folder

    def fit(self, shapes, correspondences) -> MapFiles:
        """Nothing to learn: checks the parameters and the folder."""
        self.folder_ = self._check()
        return self

    def match(self, source: Any, target: Any, queries: np.ndarray) -> np.ndarray:
        for shape in (source, target):
            if not shape.name:
                raise ValueError("maps: the dataset's shapes have no names to find files by")
        spectra = None if self.spectra is None else Path(self.spectra).expanduser()
        point_map = read_map(self.folder_, source, target, self.format, self.index_base,
                             self.direction, self.mat_key, spectra)
        return point_map[np.asarray(queries, dtype=np.int64)]

    def audit(self, dataset) -> list[dict[str, str]]:
        """Problems of the folder as a whole: files that name no pair of ``dataset``."""
        folder = self._check()
        names = {record.name for record in dataset.records}
        out = []
        for path in sorted(folder.iterdir()):
            if path.suffix not in _EXTENSIONS or path.name.startswith("."):
                continue
            if pair_of_file(path, names) is None:
                out.append({"file": str(path), "message": f"{path}: names no pair of shapes of "
                            f"dataset {dataset.name} (expected SOURCE-TARGET{path.suffix} with "
                            "two of its shape names)"})
        return out
