"""Read and check ``.vts`` correspondence files and published pair lists.

A ``.vts`` file holds one integer vertex index a line. Two semantics are in use, and
both become a shape's ``template_to_vertex`` (``(n_template,) int64``, 0-based, ``-1``
where absent):

``"samples"`` (Ren et al. 2018, FAUST_r / TOSCA_r)
    Row ``k`` is the vertex of this shape that matches template *sample* ``k``. The
    template is a set of sample points; every shape of a group has a file of the same
    length (``sampleID.vts`` says which template vertex each sample is).
``"dense"`` (remeshed SCAPE and similar)
    One row per *vertex of the template mesh* (12,500 rows for SCAPE): row ``k`` is the
    vertex of this shape that matches template vertex ``k``. The file length must equal
    the template's vertex count.

The index base (0 or 1) is a parameter and is checked against the data: a 1-based
file cannot contain ``0``, and an index past the shape's vertex count is an error
naming the file and line. The value ``-1`` marks "no vertex" in either base.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np

from shapebench.datasets.base import DatasetError

logger = logging.getLogger(__name__)

VTS_SEMANTICS = ("samples", "dense")


def check_index_base(index_base: int) -> int:
    if index_base not in (0, 1):
        raise ValueError(f"index_base must be 0 or 1, got {index_base!r}")
    return int(index_base)


def check_semantics(semantics: str) -> str:
    if semantics not in VTS_SEMANTICS:
        raise ValueError(f"vts semantics must be one of {VTS_SEMANTICS}, got {semantics!r}")
    return semantics


def read_int_lines(path: Path) -> np.ndarray:
    """Strictly one integer per line: blank lines, extra fields and overflow are errors.

    Only the final newline may follow the last integer.
    """
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({type(exc).__name__})") from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the final newline
    if not text.strip():
        raise DatasetError(f"{path}: empty file")
    values = None
    with warnings.catch_warnings():  # fast path; any oddity falls through to the slow one
        warnings.simplefilter("error")
        try:
            values = np.fromstring(text, dtype=np.int64, sep=" ")
        except (ValueError, DeprecationWarning):
            values = None
    if (values is not None and values.size == len(lines) and all(map(str.strip, lines))
            and not np.isin(values, (_INT64.min, _INT64.max)).any()):
        return values
    for number, line in enumerate(lines, start=1):
        fields = line.split()
        if not fields:
            raise DatasetError(f"{path}, line {number}: expected one integer, got a blank "
                               f"line")
        if len(fields) != 1:
            raise DatasetError(f"{path}, line {number}: expected one integer, got "
                               f"{len(fields)} values")
        try:
            value = int(fields[0])
        except ValueError:
            raise DatasetError(f"{path}, line {number}: expected one integer, got "
                               f"{fields[0][:20]!r}") from None
        if not _INT64.min < value < _INT64.max:
            raise DatasetError(f"{path}, line {number}: index of {len(fields[0])} digits "
                               f"does not fit in 64 bits")
    return np.array([int(line) for line in lines], dtype=np.int64)


_INT64 = np.iinfo(np.int64)

#: With at least this many ``.vts`` files in a dataset and none confirming the declared
#: index base, :func:`check_index_base_evidence` raises instead of warning. A correct
#: 1-based file contains its last vertex ``n`` with probability ~0.44 on FAUST_r and
#: TOSCA_r (44 of 100, 33 of 76 files), so 16 files all without it happen by chance with
#: probability ~1e-4.
BASE_EVIDENCE_FILES = 16


def check_index_base_evidence(indices: list[np.ndarray], n_vertices: list[int],
                              index_base: int, where: str) -> bool:
    """Check that the data confirm the declared base, not merely fail to contradict it.

    A file read with the wrong base and no index ``0`` (or ``n``) loads shifted by one
    vertex without any out-of-range error. So some file must show the declared base: a
    1-based file uses the last vertex (raw index ``n``), a 0-based one the first (raw 0).

    Parameters
    ----------
    indices : list of (n_rows,) int64
        The files' 0-based indices, as returned by :func:`read_vts`.
    n_vertices : list of int
        The vertex count of each file's shape.
    index_base : {0, 1}
    where : str
        The dataset, for messages.

    Returns
    -------
    bool
        True when some file confirms the base. With fewer than
        :data:`BASE_EVIDENCE_FILES` files an unconfirmed base is logged as a warning.

    Raises
    ------
    DatasetError
        When at least :data:`BASE_EVIDENCE_FILES` files and none confirms the base.
    """
    if not indices:
        return True
    target = [n - 1 if index_base == 1 else 0 for n in n_vertices]
    if any((t2v == t).any() for t2v, t in zip(indices, target, strict=True)):
        return True
    raw = "n (the last vertex)" if index_base == 1 else "0 (the first vertex)"
    other = 1 - index_base
    message = (f"{where}: index_base={index_base} is not confirmed by the data: none of its "
               f"{len(indices)} .vts files uses index {raw}, which a {index_base}-based file "
               f"may contain; if the files are {other}-based, every correspondence is "
               f"shifted by one vertex (pass index_base={other})")
    if len(indices) >= BASE_EVIDENCE_FILES:
        raise DatasetError(message)
    logger.warning(message)
    return False


def check_index_base_of_files(paths: list[Path], indices: list[np.ndarray],
                              n_vertices: list[int], index_base: int,
                              max_siblings: int = 256) -> bool:
    """The loaders' index-base check for ``.vts`` files given on their own (``match``).

    Two files rarely prove their base (a 1-based file holds its last vertex with
    probability ~0.44), and a wrong base shifts every index by one vertex without an
    out-of-range error. So, as a loader weighs all the files of its dataset
    (:func:`check_index_base_evidence`), the other ``.vts`` files in the same folders
    are read too (their raw integers, at most ``max_siblings``): a ``0`` in any of them
    confirms a 0-based reading and refutes a 1-based one; no ``0`` in at least
    :data:`BASE_EVIDENCE_FILES` files refutes a 0-based reading.

    Parameters
    ----------
    paths : list of Path
        The files given.
    indices : list of (n_rows,) int64
        Their 0-based indices as :func:`read_vts` returned them.
    n_vertices : list of int
        The vertex count of each file's shape.
    index_base : {0, 1}

    Returns
    -------
    bool
        True when the files (or their neighbours) confirm the base; False (and a
        warning) when too few files say either way.

    Raises
    ------
    DatasetError
        When the files and their neighbours contradict the declared base.
    """
    paths = [Path(p) for p in paths]
    own = [n - 1 if index_base == 1 else 0 for n in n_vertices]
    if any((t2v == t).any() for t2v, t in zip(indices, own, strict=True)):
        return True
    given = {p.resolve() for p in paths}
    folders = sorted({p.resolve().parent for p in paths})
    siblings = sorted(p for folder in folders for p in folder.glob("*.vts")
                      if p.resolve() not in given)[:max_siblings]
    with_zero, n_read = None, len(paths)
    for path in siblings:
        try:
            raw = read_int_lines(path)
        except DatasetError:  # not ours to judge: only the files given must be valid
            continue
        n_read += 1
        if with_zero is None and (raw == 0).any():
            with_zero = path
    where = ", ".join(str(f) for f in folders)
    if index_base == 1 and with_zero is not None:
        raise DatasetError(f"{with_zero}: index 0 in a .vts file beside {paths[0].name}: the "
                           f"files in {where} count from 0, so reading {paths[0].name} as "
                           "1-based shifts every correspondence by one vertex (pass "
                           "--index-base 0)")
    if index_base == 0 and with_zero is not None:
        return True
    if n_read >= BASE_EVIDENCE_FILES:
        if index_base == 1:
            return True  # no 0 in any of n_read files: they count from 1
        raise DatasetError(f"{where}: index_base=0 is not confirmed by the data: none of its "
                           f"{n_read} .vts files uses index 0, which 0-based files contain; "
                           "if they are 1-based, every correspondence is shifted by one "
                           "vertex (pass --index-base 1)")
    logger.warning("%s: index_base=%d is not confirmed by the data (%d .vts files, none "
                   "using index %s); a wrong base shifts every correspondence by one vertex",
                   where, index_base, n_read, "n" if index_base == 1 else "0")
    return False


def read_vts(path: str | Path, index_base: int = 1, n_vertices: int | None = None,
             expected_length: int | None = None) -> np.ndarray:
    """Read a ``.vts`` file as 0-based vertex indices.

    Parameters
    ----------
    path : str or Path
    index_base : {0, 1}
        How the file counts vertices. ``-1`` means "no vertex" in either base.
    n_vertices : int, optional
        Vertex count of the shape the indices refer to; indices must be below it.
    expected_length : int, optional
        Required number of rows (the template size).

    Returns
    -------
    (n_rows,) int64
        0-based vertex indices, ``-1`` where absent.

    Raises
    ------
    DatasetError
        Missing or unreadable file, a non-integer line, a ``0`` in a 1-based file, an
        index out of range, or the wrong number of rows; the message names the file
        and (where there is one) the line.
    """
    path = Path(path)
    base = check_index_base(index_base)
    raw = read_int_lines(path)
    if expected_length is not None and raw.size != expected_length:
        raise DatasetError(f"{path}: {raw.size} rows, expected {expected_length} "
                           "(one per template point)")
    absent = raw == -1
    bad = np.flatnonzero((raw < base) & ~absent)
    if bad.size:
        line = int(bad[0]) + 1
        if base == 1 and raw[bad[0]] == 0:
            raise DatasetError(f"{path}, line {line}: index 0 in a file read as 1-based "
                               "(pass index_base=0 if the file counts from 0)")
        raise DatasetError(f"{path}, line {line}: negative index {raw[bad[0]]} "
                           "(only -1, meaning 'no vertex', is allowed)")
    indices = np.where(absent, -1, raw - base)
    if n_vertices is not None:
        over = np.flatnonzero(indices >= n_vertices)
        if over.size:
            line = int(over[0]) + 1
            hint = ""
            if base == 0 and raw[over[0]] == n_vertices:
                hint = " (is the file 1-based? pass index_base=1)"
            raise DatasetError(f"{path}, line {line}: index {raw[over[0]]} is out of range "
                               f"for a shape with {n_vertices} vertices{hint}")
    return indices


def read_pairs(path: str | Path) -> list[tuple[str, str]]:
    """Read a published pair list: two shape names a line (tab or space separated).

    Blank lines and lines starting with ``#`` are skipped.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read the pair list ({type(exc).__name__})") from None
    pairs: list[tuple[str, str]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split()
        if len(fields) != 2:
            raise DatasetError(f"{path}, line {number}: expected two shape names, "
                               f"got {len(fields)} fields")
        pairs.append((fields[0], fields[1]))
    return pairs
