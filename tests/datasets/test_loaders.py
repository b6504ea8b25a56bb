"""Loaders, ``.vts`` reading, registry and CLI on small files written in the real formats.

Every dataset here is built from an icosphere "template" in a few poses; each shape is
the posed template with its vertices shuffled by a known permutation (as an
independently remeshed shape has its own vertex order). The ``.vts`` files are written
from those permutations, so a ground-truth pair ``(i, j)`` between shapes A and B is
correct exactly when ``perm_A[i] == perm_B[j]`` (both are the same template vertex).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from shapebench.cli import main as cli_main
from shapebench.datasets import (
    Dataset,
    DatasetError,
    MeshRecord,
    dataset_names,
    ground_truth_pairs,
    list_datasets,
    load_dataset,
    register_dataset,
)
from shapebench.datasets.registry import get_entry, locate_dataset
from shapebench.datasets.vts import read_pairs, read_vts
from shapebench.geometry.io import write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape


# -- building small datasets -------------------------------------------------------------
def posed(template: Shape, i: int) -> Shape:
    """A smooth non-rigid deformation of ``template``, different for each ``i``."""
    v = template.vertices
    stretch = np.array([1.0 + 0.05 * i, 1.0, 1.0 - 0.03 * i])
    return template.with_vertices(v * stretch + 0.02 * i * np.sin(3.0 * v[:, [1, 2, 0]]))


def remeshed(template: Shape, i: int, rng: np.random.Generator) -> tuple[Shape, np.ndarray]:
    """Posed template with shuffled vertices: vertex ``j`` is template vertex ``perm[j]``."""
    perm = rng.permutation(template.n_vertices)
    return posed(template, i).permuted(perm), perm


def mirror_map(template: Shape) -> np.ndarray:
    """Template vertex of the x-mirror image of each template vertex (icospheres are
    symmetric under x -> -x)."""
    mirrored = template.vertices * np.array([-1.0, 1.0, 1.0])
    dist, index = cKDTree(template.vertices).query(mirrored)
    assert dist.max() < 1e-9 and sorted(index) == list(range(template.n_vertices))
    return index


def write_lines(path: Path, values) -> None:
    path.write_text("".join(f"{v}\n" for v in values))


def inverse(perm: np.ndarray) -> np.ndarray:
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    return inv


def write_ren_folder(folder: Path, groups: dict[str, tuple[Shape, list[str], int]],
                     rng: np.random.Generator, base: int = 1,
                     sample_file=lambda group: "sampleID.vts") -> dict:
    """Ren et al. layout: vtx_5k/NAME.off, vtx_5k/corres/NAME.vts, NAME.sym.vts, sampleID.

    ``groups`` maps a group to (template, names, number of samples). Returns, per name,
    ``(perm, sample_ids, mirror)``.
    """
    corres = folder / "vtx_5k" / "corres"
    corres.mkdir(parents=True)
    truth = {}
    for group, (template, names, n_samples) in groups.items():
        sample_ids = rng.choice(template.n_vertices, n_samples, replace=False)
        mirror = mirror_map(template)
        write_lines(corres / sample_file(group), sample_ids + base)
        for i, name in enumerate(names):
            shape, perm = remeshed(template, i, rng)
            write_mesh(folder / "vtx_5k" / f"{name}.off", shape)
            inv = inverse(perm)
            write_lines(corres / f"{name}.vts", inv[sample_ids] + base)
            write_lines(corres / f"{name}.sym.vts", inv[mirror[sample_ids]] + base)
            truth[name] = (perm, sample_ids, mirror)
    return truth


def assert_correct(dataset: Dataset, truth: dict, a: str, b: str) -> None:
    """Ground truth (plain and symmetric) names the same template vertices in A and B."""
    pairs = dataset.ground_truth(a, b)
    perm_a, samples, mirror = truth[a]
    perm_b = truth[b][0]
    assert len(pairs) == len(samples)
    np.testing.assert_array_equal(perm_a[pairs[:, 0]], perm_b[pairs[:, 1]])
    sym = dataset.ground_truth(a, b, symmetric=True)
    np.testing.assert_array_equal(mirror[perm_a[sym[:, 0]]], perm_b[sym[:, 1]])


FAUST_NAMES = ["tr_reg_000", "tr_reg_001", "tr_reg_012", "tr_reg_075", "tr_reg_085"]


@pytest.fixture
def faust_r_root(tmp_path, rng):
    """A data folder holding SGA18/FAUST in the Ren layout (1-based, 20 samples)."""
    folder = tmp_path / "SGA18" / "FAUST"
    truth = write_ren_folder(folder, {"all": (icosphere(1), FAUST_NAMES, 20)}, rng)
    (folder / "test_pairs.txt").write_text("tr_reg_000\ttr_reg_001\ntr_reg_012\ttr_reg_085\n\n")
    return tmp_path, folder, truth


# -- .vts files ------------------------------------------------------------------------------
def test_read_vts_both_bases_and_absent_marker(tmp_path):
    write_lines(tmp_path / "one.vts", [1, 5, -1, 3])
    write_lines(tmp_path / "zero.vts", [0, 4, -1, 2])
    expected = [0, 4, -1, 2]
    np.testing.assert_array_equal(read_vts(tmp_path / "one.vts", 1, n_vertices=5), expected)
    np.testing.assert_array_equal(read_vts(tmp_path / "zero.vts", 0, n_vertices=5), expected)
    assert read_vts(tmp_path / "one.vts").dtype == np.int64


def test_read_vts_zero_in_one_based_file_names_file_and_line(tmp_path):
    write_lines(tmp_path / "a.vts", [3, 1, 0, 2])
    with pytest.raises(DatasetError, match=r"a\.vts, line 3: index 0 in a file read as 1-based"):
        read_vts(tmp_path / "a.vts", index_base=1)


def test_read_vts_out_of_range_names_file_and_line(tmp_path):
    write_lines(tmp_path / "a.vts", [0, 1, 5, 2])
    with pytest.raises(DatasetError, match=r"a\.vts, line 3: index 5 is out of range for a "
                                           r"shape with 5 vertices \(is the file 1-based"):
        read_vts(tmp_path / "a.vts", index_base=0, n_vertices=5)
    write_lines(tmp_path / "b.vts", [1, 9])
    with pytest.raises(DatasetError, match=r"b\.vts, line 2: index 9 is out of range"):
        read_vts(tmp_path / "b.vts", index_base=1, n_vertices=5)


@pytest.mark.parametrize(("text", "problem"), [
    ("1\n2.5\n", r"line 2: expected one integer, got '2\.5'"),
    ("1 2\n3\n", r"line 1: expected one integer"),
    ("1\n\n3\n", r"line 2: expected one integer"),
    ("1\n-4\n", r"line 2: negative index -4"),
    ("\n\n", r"empty file"),
])
def test_read_vts_malformed(tmp_path, text, problem):
    (tmp_path / "bad.vts").write_text(text)
    with pytest.raises(DatasetError, match=problem):
        read_vts(tmp_path / "bad.vts", index_base=1)


def test_read_vts_missing_file_and_wrong_length(tmp_path):
    with pytest.raises(DatasetError, match=r"nope\.vts: file not found"):
        read_vts(tmp_path / "nope.vts")
    write_lines(tmp_path / "a.vts", [1, 2, 3])
    with pytest.raises(DatasetError, match=r"a\.vts: 3 rows, expected 4"):
        read_vts(tmp_path / "a.vts", expected_length=4)


def test_read_pairs(tmp_path):
    (tmp_path / "p.txt").write_text("a\tb\n# comment\nc d\n\n")
    assert read_pairs(tmp_path / "p.txt") == [("a", "b"), ("c", "d")]
    (tmp_path / "q.txt").write_text("a b c\n")
    with pytest.raises(DatasetError, match=r"q\.txt, line 1: expected two shape names"):
        read_pairs(tmp_path / "q.txt")


# -- faust_r (Ren layout) ------------------------------------------------------------------
def test_faust_r_loads_ren_layout(faust_r_root):
    data, folder, truth = faust_r_root
    dataset = load_dataset("faust_r", root=data, progress=False)  # found under SGA18/FAUST
    assert dataset.root == str(folder)
    assert dataset.names == FAUST_NAMES
    assert dataset.test_pairs == (("tr_reg_000", "tr_reg_001"), ("tr_reg_012", "tr_reg_085"))
    record = dataset["tr_reg_075"]
    assert record.metadata["subject"] == 7 and record.metadata["pose"] == 5
    assert record.n_template == 20 and record.symmetric_to_vertex is not None
    for a, b in [("tr_reg_000", "tr_reg_001"), ("tr_reg_012", "tr_reg_085"),
                 ("tr_reg_085", "tr_reg_000")]:
        assert_correct(dataset, truth, a, b)
    # the paper split (0-69 / 70-79 / 80-99) and the FAUST_r one (0-79 / 80-99)
    assert dataset.splits["train"] == ("tr_reg_000", "tr_reg_001", "tr_reg_012")
    assert dataset.splits["val"] == ("tr_reg_075",)
    assert dataset.splits["test"] == ("tr_reg_085",)
    ren = load_dataset("faust_r", root=folder, split="ren", progress=False)
    assert ren.splits["train"] == ("tr_reg_000", "tr_reg_001", "tr_reg_012", "tr_reg_075")
    assert ren.splits["val"] == () and ren.splits["test"] == ("tr_reg_085",)


def test_faust_r_root_from_environment(faust_r_root, monkeypatch):
    data, folder, _ = faust_r_root
    monkeypatch.setenv("SHAPEBENCH_DATA", str(data))
    assert load_dataset("faust_r", progress=False).root == str(folder)
    monkeypatch.delenv("SHAPEBENCH_DATA")
    with pytest.raises(DatasetError, match="SHAPEBENCH_DATA is not set"):
        load_dataset("faust_r", progress=False)


def test_faust_r_zero_based_option(tmp_path, rng):
    truth = write_ren_folder(tmp_path, {"all": (icosphere(1), FAUST_NAMES[:2], 10)}, rng, base=0)
    dataset = load_dataset("faust_r", root=tmp_path, index_base=0, progress=False)
    assert_correct(dataset, truth, "tr_reg_000", "tr_reg_001")
    assert dataset.info["index_base"] == 0


def test_faust_r_mismatched_index_base(tmp_path, rng):
    """A 0-based set read as 1-based fails on its first 0, naming the file and line."""
    write_ren_folder(tmp_path, {"all": (icosphere(1), FAUST_NAMES[:2], 42)}, rng, base=0)
    with pytest.raises(DatasetError, match=r"sampleID\.vts, line \d+: index 0 in a file read "
                                           r"as 1-based"):
        load_dataset("faust_r", root=tmp_path, progress=False)


def test_faust_r_index_out_of_range(faust_r_root):
    _, folder, _ = faust_r_root
    write_lines(folder / "vtx_5k" / "corres" / "tr_reg_001.vts", [1] * 19 + [43])
    with pytest.raises(DatasetError, match=r"tr_reg_001\.vts, line 20: index 43 is out of "
                                           r"range for a shape with 42 vertices"):
        load_dataset("faust_r", root=folder, progress=False)


def test_faust_r_missing_vts(faust_r_root):
    _, folder, _ = faust_r_root
    (folder / "vtx_5k" / "corres" / "tr_reg_012.vts").unlink()
    with pytest.raises(DatasetError, match=r"tr_reg_012\.vts: ground-truth \.vts file not found"):
        load_dataset("faust_r", root=folder, progress=False)


def test_faust_r_vts_of_wrong_length(faust_r_root):
    _, folder, _ = faust_r_root
    write_lines(folder / "vtx_5k" / "corres" / "tr_reg_012.vts", range(1, 20))
    with pytest.raises(DatasetError, match=r"tr_reg_012\.vts: 19 rows, expected 20"):
        load_dataset("faust_r", root=folder, progress=False)


def test_faust_r_missing_mesh_and_unknown_pair(faust_r_root):
    data, folder, _ = faust_r_root
    (folder / "test_pairs.txt").write_text("tr_reg_000\ttr_reg_099\n")
    with pytest.raises(DatasetError, match=r"test_pairs\.txt: pair 1 names shape "
                                           r"'tr_reg_099'"):
        load_dataset("faust_r", root=folder, progress=False)
    with pytest.raises(DatasetError, match=r"faust_r: no folder with vtx_5k/corres/sampleID"):
        load_dataset("faust_r", root=data / "elsewhere", progress=False)


# -- tosca_r: classes with their own templates ---------------------------------------------
@pytest.fixture
def tosca_r_root(tmp_path, rng):
    folder = tmp_path / "TOSCA_Isometric"
    groups = {"cat": (icosphere(1), ["cat0", "cat10", "cat2", "cat1"], 15),
              "wolf": (icosphere(0), ["wolf0", "wolf1"], 6),
              "michael": (icosphere(1), ["michael0", "michael1", "michael2"], 12)}
    truth = write_ren_folder(folder, groups, rng, sample_file=lambda g: f"{g}_sampleID.vts")
    (folder / "test_pairs.txt").write_text("cat0\tcat1\nwolf0\twolf1\n")
    return tmp_path, folder, truth


def test_tosca_r_classes_and_cross_class_pairs(tosca_r_root):
    data, folder, truth = tosca_r_root
    dataset = load_dataset("tosca_r", root=data, progress=False)
    assert dataset.names == ["cat0", "cat1", "cat2", "cat10", "michael0", "michael1",
                             "michael2", "wolf0", "wolf1"]  # natural order
    assert {g: len(m) for g, m in dataset.groups.items()} == {"cat": 4, "michael": 3, "wolf": 2}
    assert dataset.info["template_points"] == {"cat": 15, "michael": 12, "wolf": 6}
    assert dataset["cat10"].metadata == {"class": "cat", "pose": 10}
    assert_correct(dataset, truth, "cat10", "cat2")
    assert_correct(dataset, truth, "wolf1", "wolf0")
    with pytest.raises(DatasetError, match="different classes and share no ground truth"):
        dataset.ground_truth("cat0", "wolf0")
    # same template size, still no shared ground truth
    with pytest.raises(DatasetError, match="different classes"):
        ground_truth_pairs(dataset["cat0"], dataset["michael0"])
    assert ("cat0", "wolf1") not in dataset.pairs("test", mode="all")
    (folder / "test_pairs.txt").write_text("cat0\twolf1\n")
    with pytest.raises(DatasetError, match=r"test pair \(cat0, wolf1\) crosses classes"):
        load_dataset("tosca_r", root=folder, progress=False)


def test_tosca_r_splits(tosca_r_root):
    _, folder, _ = tosca_r_root
    michael = load_dataset("tosca_r", root=folder, split="michael", progress=False)
    assert michael.splits["test"] == ("michael0", "michael1", "michael2")
    assert michael.splits["train"] == ()
    cat = load_dataset("tosca_r", root=folder, split="cat", seed=3, progress=False)
    train, test = set(cat.splits["train"]), set(cat.splits["test"])
    assert len(train) == 2 and not train & test and train | test == set(cat.groups["cat"])
    again = load_dataset("tosca_r", root=folder, split="cat", seed=3, progress=False)
    assert again.splits["train"] == cat.splits["train"]
    with pytest.raises(ValueError, match="unknown split 'dog'"):
        load_dataset("tosca_r", root=folder, split="dog", progress=False)


def test_tosca_r_humans_and_animals_splits(tosca_r_root):
    _, folder, _ = tosca_r_root
    humans = load_dataset("tosca_r", root=folder, split="humans", progress=False)
    assert humans.splits["test"] == ("michael0", "michael1", "michael2")
    assert humans.splits["train"] == ()
    animals = load_dataset("tosca_r", root=folder, split="animals", seed=3, progress=False)
    cat = load_dataset("tosca_r", root=folder, split="cat", seed=3, progress=False)
    wolf = load_dataset("tosca_r", root=folder, split="wolf", seed=3, progress=False)
    # the union of the per-class halves, chosen with the same seeds as split=CLASS
    assert animals.splits["train"] == cat.splits["train"] + wolf.splits["train"]
    assert animals.splits["test"] == cat.splits["test"] + wolf.splits["test"]
    assert not set(animals.splits["train"]) & set(animals.splits["test"])
    assert not set(animals.splits["test"]) & set(humans.splits["test"])
    # evaluation pairs stay within a class, where the ground truth is
    pairs = animals.pairs("test", mode="all")
    assert pairs and all(animals[a].group == animals[b].group for a, b in pairs)


def test_tosca_r_noniso_same_layout(tosca_r_root, tmp_path):
    _, folder, _ = tosca_r_root
    target = tmp_path / "TOSCA_nonIsometric"
    folder.rename(target)
    dataset = load_dataset("tosca_r_noniso", root=tmp_path, progress=False)
    assert dataset.name == "tosca_r_noniso" and len(dataset) == 9


# -- tosca (original meshes, identity ground truth) ----------------------------------------
def write_vert_tri(folder: Path, name: str, shape: Shape) -> None:
    np.savetxt(folder / f"{name}.vert", shape.vertices, fmt="%.10f")
    np.savetxt(folder / f"{name}.tri", shape.faces + 1, fmt="%d")


def test_tosca_off_and_vert_tri(tmp_path):
    folder = tmp_path / "TOSCA_hires"
    folder.mkdir()
    cat, wolf = icosphere(1), icosphere(0)
    write_mesh(folder / "cat0.off", posed(cat, 0))
    write_vert_tri(folder, "cat1", posed(cat, 1))
    write_vert_tri(folder, "wolf0", posed(wolf, 0))
    write_mesh(folder / "wolf1.off", posed(wolf, 2))
    dataset = load_dataset("tosca", root=tmp_path, progress=False)
    assert dataset.names == ["cat0", "cat1", "wolf0", "wolf1"]
    np.testing.assert_allclose(dataset["cat1"].shape.vertices, posed(cat, 1).vertices,
                               atol=1e-9)
    np.testing.assert_array_equal(dataset["cat1"].shape.faces, cat.faces)  # 1-based .tri
    pairs = dataset.ground_truth("wolf0", "wolf1")
    np.testing.assert_array_equal(pairs, np.stack([np.arange(12)] * 2, axis=1))
    with pytest.raises(DatasetError, match="different classes"):
        dataset.ground_truth("cat0", "wolf1")
    assert dataset.pairs("test") == [("cat0", "cat1"), ("cat1", "cat0"), ("wolf0", "wolf1"),
                                     ("wolf1", "wolf0")]


def test_tosca_class_with_different_vertex_counts(tmp_path):
    write_mesh(tmp_path / "dog0.off", icosphere(1))
    write_mesh(tmp_path / "dog1.off", icosphere(2))
    with pytest.raises(DatasetError, match=r"dog1\.off has 162 vertices but .*dog0\.off has 42"):
        load_dataset("tosca", root=tmp_path, progress=False)


# -- faust (MPI-FAUST registrations, PLY) --------------------------------------------------
def test_faust_ply_registrations(tmp_path):
    import pymeshlab

    folder = tmp_path / "MPI-FAUST" / "training" / "registrations"
    folder.mkdir(parents=True)
    template = icosphere(1)
    for index in (0, 5, 71, 93):
        shape = posed(template, index % 7)
        path = folder / f"tr_reg_{index:03d}.ply"
        if index % 2:  # binary PLY, as MeshLab writes it
            meshes = pymeshlab.MeshSet()
            meshes.add_mesh(pymeshlab.Mesh(shape.vertices, shape.faces))
            meshes.save_current_mesh(str(path), binary=True)
        else:
            write_mesh(path, shape)
    (folder / "notes.txt").write_text("not a mesh")
    dataset = load_dataset("faust", root=tmp_path, progress=False)
    assert dataset.names == ["tr_reg_000", "tr_reg_005", "tr_reg_071", "tr_reg_093"]
    np.testing.assert_allclose(dataset["tr_reg_071"].shape.vertices,
                               posed(template, 1).vertices, atol=1e-6)
    np.testing.assert_array_equal(dataset["tr_reg_005"].template_to_vertex, np.arange(42))
    assert dataset["tr_reg_093"].metadata["subject"] == 9
    assert dataset.splits["train"] == ("tr_reg_000", "tr_reg_005")
    assert dataset.splits["val"] == ("tr_reg_071",)
    assert dataset.splits["test"] == ("tr_reg_093",)


# -- scape: original (identity) and remeshed (dense .vts) -----------------------------------
def test_scape_original_paper_split(tmp_path):
    folder = tmp_path / "SCAPE"
    folder.mkdir()
    template = icosphere(0)
    for index in range(72):
        write_mesh(folder / f"mesh{index:03d}.off", posed(template, index % 5))
    dataset = load_dataset("scape", root=tmp_path, progress=False)
    assert dataset.info["mode"] == "original" and len(dataset) == 72
    train = {dataset[n].metadata["index"] for n in dataset.splits["train"]}
    assert train == set(range(20, 40)) | set(range(50, 71))
    val, test = dataset.splits["val"], dataset.splits["test"]
    assert len(val) == 5 and len(test) == 26 and not set(val) & set(test)
    assert not {dataset[n].metadata["index"] for n in val + test} & train
    other = load_dataset("scape", root=tmp_path, seed=1, progress=False)
    assert other.splits["val"] != val  # the validation shapes depend on the seed
    np.testing.assert_array_equal(dataset.ground_truth("mesh000", "mesh071"),
                                  np.stack([np.arange(12)] * 2, axis=1))


def test_scape_remeshed_dense_vts(tmp_path, rng):
    folder = tmp_path / "SCAPE_r"
    (folder / "shapes").mkdir(parents=True)
    (folder / "corres").mkdir()
    template = icosphere(1)
    perms = {}
    for index in range(3):
        shape, perm = remeshed(template, index, rng)
        name = f"mesh{index:03d}"
        write_mesh(folder / "shapes" / f"{name}.off", shape)
        dense = inverse(perm) + 1  # one row per template vertex
        if index == 2:
            dense[:5] = -1  # template vertices this shape does not have
        write_lines(folder / "corres" / f"{name}.vts", dense)
        perms[name] = perm
    dataset = load_dataset("scape", root=tmp_path, template_size=42, progress=False)
    assert dataset.info["mode"] == "remeshed" and dataset.info["vts_semantics"] == "dense"
    pairs = dataset.ground_truth("mesh000", "mesh002")
    assert len(pairs) == 42 - 5
    np.testing.assert_array_equal(perms["mesh000"][pairs[:, 0]], perms["mesh002"][pairs[:, 1]])
    assert set(perms["mesh000"][pairs[:, 0]]) == set(range(5, 42))
    with pytest.raises(DatasetError, match=r"mesh000\.vts: 42 rows, expected 12500"):
        load_dataset("scape", root=tmp_path, progress=False)  # default: SCAPE's 12,500


# -- folder: a user's own data --------------------------------------------------------------
def test_folder_dense_zero_based_with_config_file(tmp_path, rng):
    template = icosphere(1)
    perms = {}
    for i, name in enumerate(["scan_a", "scan_b", "scan_c"]):
        shape, perm = remeshed(template, i, rng)
        write_mesh(tmp_path / f"{name}.ply", shape)
        write_lines(tmp_path / f"{name}.vts", inverse(perm))  # 0-based, beside the meshes
        perms[name] = perm
    (tmp_path / "dataset.toml").write_text(
        'name = "mine"\nindex_base = 0\nvts_semantics = "dense"\ntemplate_size = 42\n'
        '[splits]\ntrain = ["scan_a"]\n')
    (tmp_path / "test_pairs.txt").write_text("scan_b scan_c\n")
    dataset = load_dataset("folder", root=tmp_path, progress=False)
    assert dataset.name == "mine" and dataset.info["index_base"] == 0
    assert dataset.splits["train"] == ("scan_a",)
    assert dataset.splits["test"] == ("scan_b", "scan_c")
    assert dataset.test_pairs == (("scan_b", "scan_c"),)
    pairs = dataset.ground_truth("scan_a", "scan_c")
    np.testing.assert_array_equal(perms["scan_a"][pairs[:, 0]], perms["scan_c"][pairs[:, 1]])
    # arguments override the file: read as 1-based, the 0 in the files is an error
    with pytest.raises(DatasetError, match=r"scan_\w\.vts, line \d+: index 0 in a file read "
                                           r"as 1-based"):
        load_dataset("folder", root=tmp_path, index_base=1, progress=False)
    with pytest.raises(DatasetError, match=r"scan_a\.vts: 42 rows, expected 40"):
        load_dataset("folder", root=tmp_path, template_size=40, progress=False)


def test_folder_samples_prefix_groups_and_identity(tmp_path, rng):
    truth = write_ren_folder(tmp_path, {"fox": (icosphere(1), ["fox0", "fox1"], 9),
                                        "owl": (icosphere(0), ["owl0", "owl1"], 4)}, rng)
    dataset = load_dataset("folder", root=tmp_path, group_by="prefix", progress=False)
    assert dataset.name == tmp_path.name
    assert dataset.groups == {"fox": ["fox0", "fox1"], "owl": ["owl0", "owl1"]}
    assert_correct(dataset, truth, "fox1", "fox0")
    with pytest.raises(DatasetError, match="different classes"):
        dataset.ground_truth("fox0", "owl0")
    with pytest.raises(DatasetError, match=r"owl0\.vts: 4 rows, expected 9"):
        load_dataset("folder", root=tmp_path, progress=False)  # one group: one template
    ident = tmp_path / "ident"
    ident.mkdir()
    for i in range(2):
        write_mesh(ident / f"pose{i}.obj", posed(icosphere(0), i))
    plain = load_dataset("folder", root=ident, progress=False)
    assert plain.info["ground_truth"] == "identity"
    assert len(plain.ground_truth("pose0", "pose1")) == 12


def test_folder_errors(tmp_path):
    with pytest.raises(DatasetError, match="no meshes found"):
        load_dataset("folder", root=tmp_path, progress=False)
    write_mesh(tmp_path / "a.off", icosphere(0))
    write_mesh(tmp_path / "b.off", icosphere(0))
    write_lines(tmp_path / "a.vts", range(1, 13))
    with pytest.raises(DatasetError, match=r"b\.vts: ground-truth \.vts file not found"):
        load_dataset("folder", root=tmp_path, progress=False)
    write_lines(tmp_path / "b.vts", [1])
    with pytest.raises(DatasetError, match=r"b\.vts: 1 rows, expected 12"):
        load_dataset("folder", root=tmp_path, progress=False)
    with pytest.raises(DatasetError, match="needs template_size"):
        load_dataset("folder", root=tmp_path, vts_semantics="dense", progress=False)
    (tmp_path / "dataset.toml").write_text("index_bsae = 0\n")
    with pytest.raises(DatasetError, match=r"dataset\.toml: unknown keys \['index_bsae'\]"):
        load_dataset("folder", root=tmp_path, progress=False)
    (tmp_path / "dataset.toml").write_text('[splits]\ntest = ["c"]\n')
    with pytest.raises(DatasetError, match=r"split 'test' names shapes that are not in the "
                                           r"folder: \['c'\]"):
        load_dataset("folder", root=tmp_path, ground_truth="identity", progress=False)


# -- Dataset and MeshRecord contracts ------------------------------------------------------
def _tiny_dataset(test_pairs=()) -> Dataset:
    shape = icosphere(0)
    records = [MeshRecord(f"s{i}", shape, np.arange(12), group="g" if i < 3 else "h")
               for i in range(5)]
    return Dataset("tiny", tuple(records), {"train": ("s0",), "val": (), "test":
                                           ("s1", "s2", "s3", "s4")}, test_pairs)


def test_dataset_pairs_modes(caplog):
    dataset = _tiny_dataset()
    everything = dataset.pairs("test", mode="all")
    assert everything == [("s1", "s2"), ("s2", "s1"), ("s3", "s4"), ("s4", "s3")]
    assert dataset.pairs("test") == everything  # no published pairs: same as "all"
    sampled = dataset.pairs("test", mode="sampled", n=2, seed=4)
    assert len(sampled) == 2 and set(sampled) <= set(everything)
    assert dataset.pairs("test", mode="sampled", n=2, seed=4) == sampled
    with pytest.raises(ValueError, match="needs n"):
        dataset.pairs("test", mode="sampled")
    with pytest.raises(ValueError, match="unknown pair mode"):
        dataset.pairs("test", mode="some")
    published = _tiny_dataset(test_pairs=(("s0", "s2"),))
    with caplog.at_level("WARNING"):
        assert published.pairs("test") == [("s0", "s2")]  # published pairs ignore the split
    assert "involve 1 shapes of the 'train' split" in caplog.text
    with pytest.raises(KeyError, match="no split 'nope'"):
        dataset.pairs("nope")


def test_dataset_and_record_validation():
    shape = icosphere(0)
    with pytest.raises(DatasetError, match="outside"):
        MeshRecord("x", shape, np.array([0, 12]))
    with pytest.raises(DatasetError, match="symmetric_to_vertex has 2 entries"):
        MeshRecord("x", shape, np.arange(3), symmetric_to_vertex=np.arange(2))
    record = MeshRecord("x", shape, np.arange(3))
    with pytest.raises(DatasetError, match="duplicate shape name"):
        Dataset("d", (record, record), {"test": ("x",)})
    with pytest.raises(DatasetError, match="unknown shapes"):
        Dataset("d", (record,), {"test": ("y",)})
    with pytest.raises(DatasetError, match="crosses classes"):
        _tiny_dataset(test_pairs=(("s0", "s4"),))
    with pytest.raises(KeyError, match="no shape 'zz'"):
        _tiny_dataset()["zz"]
    assert not record.template_to_vertex.flags.writeable


# -- registry and CLI -----------------------------------------------------------------------
def test_registry_names_and_suggestions():
    assert {"faust_r", "tosca_r", "tosca_r_noniso", "tosca", "faust", "scape", "folder",
            "synthetic"} <= set(dataset_names())
    assert get_entry("synthetic").loader == "shapebench.datasets.synthetic:load_synthetic"
    with pytest.raises(KeyError, match="Did you mean 'faust_r'"):
        load_dataset("faust_rr")
    with pytest.raises(ValueError, match="already registered"):
        register_dataset("faust_r", "folder")


def test_register_own_folder_with_bound_options(tmp_path, rng):
    template = icosphere(0)
    for i in range(2):
        shape, perm = remeshed(template, i, rng)
        write_mesh(tmp_path / f"p{i}.off", shape)
        write_lines(tmp_path / f"p{i}.vts", inverse(perm))
    register_dataset("my_test_scans", "folder", summary="test scans", root=str(tmp_path),
                     index_base=0, replace=True)
    dataset = load_dataset("my_test_scans", progress=False)
    assert dataset.info["index_base"] == 0 and len(dataset.ground_truth("p0", "p1")) == 12
    assert locate_dataset("my_test_scans").found


def test_list_datasets_reports_what_is_found(faust_r_root, monkeypatch):
    data, folder, _ = faust_r_root
    rows = {row.name: row for row in list_datasets(data)}
    assert rows["faust_r"].found and rows["faust_r"].path == str(folder)
    assert not rows["tosca_r"].found and not rows["scape"].found
    assert rows["synthetic"].found and rows["synthetic"].path is None
    monkeypatch.delenv("SHAPEBENCH_DATA", raising=False)
    assert "not set" in {row.name: row for row in list_datasets()}["faust"].note


def test_cli_list_and_info(faust_r_root, capsys):
    data, _, _ = faust_r_root
    assert cli_main(["datasets", "list", "--root", str(data)]) == 0
    out = capsys.readouterr().out
    for name in ("faust_r", "tosca_r", "tosca", "faust", "scape", "folder", "synthetic"):
        assert f"\n{name} " in f"\n{out}"
    assert cli_main(["datasets", "info", "faust_r", "--root", str(data), "-o", "split=ren",
                     "-o", "progress=false"]) == 0
    out = capsys.readouterr().out
    assert "shapes           5" in out and "published pairs  2" in out
    assert "train 4, val 0, test 1" in out
    assert cli_main(["datasets", "info", "tosca_r", "--root", str(data)]) == 2
    assert "no folder with" in capsys.readouterr().err
