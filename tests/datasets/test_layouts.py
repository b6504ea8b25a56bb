"""Datasets as their publishers lay them out, loaded by options alone (issue 16).

Every layout here is written by the test itself, from an icosphere "template" whose
shapes are posed and vertex-shuffled copies: the ``.vts`` rows written from the
permutations make a ground-truth pair ``(i, j)`` between A and B correct exactly when
``perm_A[i] == perm_B[j]``. No real data is read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shapebench.datasets import DatasetError, load_dataset, register_dataset
from shapebench.datasets.registry import _REGISTRY
from shapebench.geometry.io import write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape


def posed(template: Shape, i: int) -> Shape:
    v = template.vertices
    stretch = np.array([1.0 + 0.05 * i, 1.0, 1.0 - 0.03 * i])
    return template.with_vertices(v * stretch + 0.02 * i * np.sin(3.0 * v[:, [1, 2, 0]]))


def write_lines(path: Path, values) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{v}\n" for v in values))


def write_shuffled(mesh_path: Path, vts_path: Path | None, template: Shape, i: int,
                   rng: np.random.Generator, base: int = 1, rows: np.ndarray | None = None
                   ) -> np.ndarray:
    """Write a posed, vertex-shuffled template and (optionally) its ``.vts``.

    ``rows``: the template vertices the ``.vts`` rows stand for (default: all, in order).
    Returns ``perm`` (vertex ``j`` of the written mesh is template vertex ``perm[j]``).
    """
    perm = rng.permutation(template.n_vertices)
    mesh_path.parent.mkdir(parents=True, exist_ok=True)
    write_mesh(mesh_path, posed(template, i).permuted(perm))
    if vts_path is not None:
        inv = np.empty_like(perm)
        inv[perm] = np.arange(perm.size)
        rows = np.arange(template.n_vertices) if rows is None else rows
        write_lines(vts_path, inv[rows] + base)
    return perm


def assert_ground_truth(dataset, perms: dict[str, np.ndarray], a: str, b: str) -> None:
    gt = dataset.ground_truth(a, b)
    assert len(gt) > 0
    np.testing.assert_array_equal(perms[a][gt[:, 0]], perms[b][gt[:, 1]])


@pytest.fixture
def rng():
    return np.random.default_rng(16)


# -- reproduction 6: the documented ``name`` option ---------------------------------------
def test_folder_name_option_passes_through(tmp_path, rng):
    template = icosphere(1)
    for i in range(3):
        write_shuffled(tmp_path / f"scan{i}.off", tmp_path / f"scan{i}.vts", template, i, rng)
    dataset = load_dataset("folder", root=tmp_path, name="my_scans")
    assert dataset.name == "my_scans" and len(dataset) == 3
    try:
        register_dataset("issue16_scans", "folder", root=str(tmp_path), name="bound_name")
        assert load_dataset("issue16_scans").name == "bound_name"
    finally:
        _REGISTRY.pop("issue16_scans", None)


# -- reproductions 3 and 4: SCAPE as released, mesh folders named by options ------------
SCAPE_TEST = [f"mesh{i:03d}" for i in range(52, 58)]
SCAPE_TRAIN = [f"mesh{i:03d}" for i in range(60, 64)]


def write_scape_release(folder: Path, rng, base: int = 1) -> dict[str, np.ndarray]:
    """``shapes_train/``, ``shapes_test/`` and ``corres/`` side by side; dense ``.vts``
    (one row per vertex of the 162-vertex template)."""
    template = icosphere(2)
    perms = {}
    for sub, names in (("shapes_train", SCAPE_TRAIN), ("shapes_test", SCAPE_TEST)):
        for i, name in enumerate(names):
            perms[name] = write_shuffled(folder / sub / f"{name}.off",
                                         folder / "corres" / f"{name}.vts", template, i, rng,
                                         base=base)
    return perms


def test_scape_release_with_split_folders_loads_by_options(tmp_path, rng):
    perms = write_scape_release(tmp_path, rng)
    # guessing finds nothing: the meshes are in shapes_train/ and shapes_test/
    with pytest.raises(DatasetError, match="mesh_dirs"):
        load_dataset("scape", root=tmp_path, progress=False)
    dataset = load_dataset("scape", root=tmp_path, template_size=162, split="folders",
                           mesh_dirs={"train": "shapes_train", "test": "shapes_test"},
                           gt_dir="corres", progress=False)
    assert dataset.splits["train"] == tuple(SCAPE_TRAIN)
    assert dataset.splits["test"] == tuple(SCAPE_TEST)
    assert dataset.info["mode"] == "remeshed"
    assert dataset.info["mesh_dirs"] == {"shapes_train": 4, "shapes_test": 6}
    assert_ground_truth(dataset, perms, "mesh052", "mesh061")
    # the generic folder loader reads the same release by the same options
    folder = load_dataset("folder", root=tmp_path, vts_semantics="dense", template_size=162,
                          mesh_dirs={"train": "shapes_train", "test": "shapes_test"},
                          gt_dir="corres", progress=False)
    assert folder.splits["train"] == tuple(SCAPE_TRAIN)
    assert folder.splits["test"] == tuple(SCAPE_TEST)
    assert_ground_truth(folder, perms, "mesh057", "mesh060")


def test_named_folders_that_are_wrong_are_clear_errors(tmp_path, rng):
    write_scape_release(tmp_path, rng)
    with pytest.raises(DatasetError, match=r"shapes_tset: mesh folder not found"):
        load_dataset("folder", root=tmp_path, mesh_dirs=["shapes_tset"], progress=False)
    with pytest.raises(DatasetError, match=r"no \.ply meshes in this folder"):
        load_dataset("folder", root=tmp_path, mesh_dirs="shapes_test", extensions="ply",
                     progress=False)
    with pytest.raises(DatasetError, match=r"corr: ground-truth folder not found"):
        load_dataset("folder", root=tmp_path, mesh_dirs="shapes_test", gt_dir="corr",
                     progress=False)
    (tmp_path / "shapes_train" / "mesh052.off").write_bytes(
        (tmp_path / "shapes_test" / "mesh052.off").read_bytes())
    with pytest.raises(DatasetError, match=r"'mesh052' is in two mesh folders"):
        load_dataset("folder", root=tmp_path, mesh_dirs=["shapes_test", "shapes_train"],
                     progress=False)


def test_scape_paper_split_on_a_partial_release_is_an_error_naming_it(tmp_path, rng):
    write_scape_release(tmp_path, rng)
    dataset = load_dataset("scape", root=tmp_path, template_size=162,
                           mesh_dirs=["shapes_test", "shapes_train"], progress=False)
    # the paper trains on 20-39 and 50-70: nothing of 52-63 is left to test on
    assert dataset.splits["test"] == ()
    with pytest.raises(DatasetError, match=r"split 'test' \(made by split='paper'\) is empty; "
                                           r"the dataset has 10 shapes: mesh052, .*mesh063"):
        dataset.pairs("test", mode="all")
    with pytest.raises(DatasetError, match=r"split 'test'"):
        dataset.pairs("test")  # "published" falls back to the split's pairs
    every = load_dataset("scape", root=tmp_path, template_size=162, split="all",
                         mesh_dirs=["shapes_test", "shapes_train"], progress=False)
    assert len(every.pairs("test", mode="all")) == 90


def test_folder_splits_from_lists_files_and_folder_names(tmp_path, rng):
    perms = write_scape_release(tmp_path, rng, base=0)
    write_lines(tmp_path / "lists" / "train.txt", ["# training shapes", *SCAPE_TRAIN[:2]])
    dataset = load_dataset("folder", root=tmp_path, mesh_dirs=["shapes_train", "shapes_test"],
                           gt_dir="corres", index_base=0, vts_semantics="dense",
                           template_size=162,
                           splits={"train": "lists/train.txt", "val": SCAPE_TRAIN[2:]},
                           progress=False)
    assert dataset.splits["train"] == tuple(SCAPE_TRAIN[:2])
    assert dataset.splits["val"] == tuple(SCAPE_TRAIN[2:])
    assert dataset.splits["test"] == tuple(SCAPE_TEST)
    assert_ground_truth(dataset, perms, "mesh060", "mesh055")
    by_name = load_dataset("folder", root=tmp_path, mesh_dirs=["shapes_train", "shapes_test"],
                           gt_dir="corres", index_base=0, splits="folders", progress=False)
    assert by_name.splits["train"] == tuple(SCAPE_TRAIN)
    assert by_name.splits["test"] == tuple(SCAPE_TEST)
    # the files are 0-based: reading them as 1-based fails on the first 0, naming the file
    with pytest.raises(DatasetError, match=r"index 0 in a file read as 1-based"):
        load_dataset("folder", root=tmp_path, mesh_dirs="shapes_test", gt_dir="corres",
                     progress=False)


def test_empty_requested_split_is_an_error_naming_split_and_shapes(tmp_path, rng):
    write_scape_release(tmp_path, rng)
    dataset = load_dataset("folder", root=tmp_path, mesh_dirs="shapes_test", gt_dir="corres",
                           splits={"train": SCAPE_TEST}, progress=False)
    with pytest.raises(DatasetError, match=r"split 'test' is empty; the dataset has 6 shapes"):
        dataset.split("test")
    assert dataset.split("val", allow_empty=True) == []


# -- reproduction 5: faust reads .ply, .off and .obj ------------------------------------
@pytest.mark.parametrize("suffix", [".ply", ".off", ".obj"])
def test_faust_registrations_in_any_format(tmp_path, suffix):
    template = icosphere(1)
    folder = tmp_path / "MPI-FAUST" / "training" / "registrations"
    folder.mkdir(parents=True)
    for i in (0, 1, 85):
        write_mesh(folder / f"tr_reg_{i:03d}{suffix}", posed(template, i))
    dataset = load_dataset("faust", root=tmp_path, split="all", progress=False)
    assert dataset.names == ["tr_reg_000", "tr_reg_001", "tr_reg_085"]
    assert dataset.info["formats"] == [suffix]
    np.testing.assert_array_equal(dataset.ground_truth("tr_reg_000", "tr_reg_085")[:, 0],
                                  np.arange(template.n_vertices))
    assert dataset["tr_reg_085"].metadata == {"index": 85, "subject": 8, "pose": 5}


def test_faust_prefers_ply_and_takes_a_named_folder(tmp_path):
    template = icosphere(1)
    (tmp_path / "regs").mkdir()
    write_mesh(tmp_path / "regs" / "tr_reg_000.off", posed(template, 0))
    write_mesh(tmp_path / "regs" / "tr_reg_000.ply", posed(template, 0))
    write_mesh(tmp_path / "regs" / "tr_reg_001.obj", posed(template, 1))
    dataset = load_dataset("faust", root=tmp_path, mesh_dirs="regs", split="all",
                           progress=False)
    assert [Path(r.shape.source).suffix for r in dataset] == [".ply", ".obj"]
    only_off = load_dataset("faust", root=tmp_path, mesh_dirs="regs", extensions=["off"],
                            split="all", progress=False)
    assert only_off.names == ["tr_reg_000"]


# -- reproduction 2: TOSCA non-isometric as released in SGA18 -------------------------------
NONISO = ["david0", "gorilla1", "gorilla5", "michael3", "victoria2"]
NONISO_PAIRS = [("gorilla1", "david0"), ("gorilla1", "victoria2"), ("gorilla5", "michael3")]


def write_noniso_release(folder: Path, rng, n_samples: int = 40,
                         lengths: dict[str, int] | None = None) -> dict[str, np.ndarray]:
    """``test_pairs.txt``, ``vtx_5k/NAME.off``, ``vtx_5k/corres/NAME.vts`` +
    ``NAME.sym.vts``, plus the release's ``maps/`` and ``segmentation/`` folders; no
    ``sampleID`` file. Every ``.vts`` indexes the same ``n_samples`` template samples."""
    template = icosphere(2)
    samples = np.sort(rng.choice(template.n_vertices, n_samples, replace=False))
    mesh_dir = folder / "vtx_5k"
    perms = {}
    for i, name in enumerate(NONISO):
        rows = samples[:lengths[name]] if lengths and name in lengths else samples
        perms[name] = write_shuffled(mesh_dir / f"{name}.off", mesh_dir / "corres" / f"{name}.vts",
                                     template, i, rng, rows=rows)
        write_lines(mesh_dir / "corres" / f"{name}.sym.vts", np.arange(1, rows.size + 1))
    write_lines(mesh_dir / "maps" / "BIM" / "gorilla1_david0.map", range(template.n_vertices))
    write_lines(mesh_dir / "segmentation" / "gorilla1_david0.gorilla1.seg.sym", [1, 2])
    (folder / "test_pairs.txt").write_text("".join(f"{a}\t{b}\n" for a, b in NONISO_PAIRS))
    return perms


def test_tosca_r_noniso_loads_the_sga18_layout_with_cross_class_pairs(tmp_path, rng):
    perms = write_noniso_release(tmp_path / "SGA18" / "TOSCA_nonIsometric", rng)
    dataset = load_dataset("tosca_r_noniso", root=tmp_path, progress=False)
    assert dataset.names == NONISO
    assert {g: len(m) for g, m in dataset.groups.items()} == {
        "david": 1, "gorilla": 2, "michael": 1, "victoria": 1}
    assert dataset.templates == {"shared": NONISO}
    assert dataset.info["template"] == "shared"
    assert list(dataset.test_pairs) == NONISO_PAIRS
    for a, b in NONISO_PAIRS:
        assert_ground_truth(dataset, perms, a, b)
        assert len(dataset.ground_truth(a, b)) == 40
    # "all" pairs cross classes too: every ordered pair of the five shapes
    assert len(dataset.pairs("test", mode="all")) == 20


def test_tosca_r_noniso_refuses_files_that_index_no_shared_template(tmp_path, rng):
    folder = tmp_path / "TOSCA_nonIsometric"
    write_noniso_release(folder, rng, lengths={"david0": 30, "michael3": 30})
    with pytest.raises(DatasetError, match=r"do not index one shared template .*30 rows: "
                                           r"david0, michael3; 40 rows: gorilla1"):
        load_dataset("tosca_r_noniso", root=folder, progress=False)
    with pytest.raises(DatasetError, match=r"test pair \(gorilla1, david0\) crosses classes "
                                           r"\(gorilla vs david\) that share no ground truth"):
        load_dataset("tosca_r_noniso", root=folder, template="class", progress=False)
    (folder / "test_pairs.txt").write_text("gorilla1\tgorilla5\n")
    per_class = load_dataset("tosca_r_noniso", root=folder, template="class", progress=False)
    assert per_class.templates["gorilla"] == ["gorilla1", "gorilla5"]
    with pytest.raises(DatasetError, match="different classes and share no ground truth"):
        per_class.ground_truth("gorilla1", "david0")


def test_folder_template_shared_gives_cross_class_ground_truth(tmp_path, rng):
    folder = tmp_path / "TOSCA_nonIsometric"
    perms = write_noniso_release(folder, rng)
    dataset = load_dataset("folder", root=folder, group_by="prefix", template="shared",
                           progress=False)
    assert set(dataset.groups) == {"david", "gorilla", "michael", "victoria"}
    assert_ground_truth(dataset, perms, "gorilla1", "victoria2")
    per_class = load_dataset("folder", root=folder, group_by="prefix", pairs_file="",
                             progress=False)
    with pytest.raises(DatasetError, match="share no ground truth"):
        per_class.ground_truth("gorilla1", "victoria2")


# -- reproduction 8: one flag, --data-root, and errors that name it --------------------------
def test_every_datasets_command_takes_data_root_and_keeps_root(tmp_path, rng, capsys,
                                                               monkeypatch):
    from shapebench.cli import build_parser, main

    write_noniso_release(tmp_path / "TOSCA_nonIsometric", rng)
    for flag in ("--data-root", "--root"):
        assert main(["datasets", "list", flag, str(tmp_path)]) == 0
        listing = capsys.readouterr().out
        assert "tosca_r_noniso  found" in listing
        assert main(["datasets", "info", "tosca_r_noniso", flag, str(tmp_path),
                     "-o", "progress=false"]) == 0
        assert "shapes           5" in capsys.readouterr().out
    run = build_parser().parse_args(["run", "--root", str(tmp_path)])
    assert run.data_root == str(tmp_path)
    # --root is an alias, not advertised
    monkeypatch.setattr("sys.argv", ["shapebench"])
    for command in (["datasets", "list"], ["datasets", "info"], ["run"]):
        with pytest.raises(SystemExit):
            main([*command, "--help"])
        text = capsys.readouterr().out
        assert "--data-root" in text and "--root" not in text.replace("--data-root", "")
    monkeypatch.delenv("SHAPEBENCH_DATA", raising=False)
    assert main(["datasets", "info", "scape"]) == 2
    err = capsys.readouterr().err
    assert "--data-root" in err and "SHAPEBENCH_DATA" in err


# -- datasets inspect: what a loader would load, for each layout of the issue -------------
def write_faust_off(folder: Path) -> None:
    template = icosphere(1)
    folder.mkdir(parents=True)
    for i in (0, 1, 80, 81):
        write_mesh(folder / f"tr_reg_{i:03d}.off", posed(template, i))


def write_nonmanifold_folder(folder: Path) -> None:
    """Three spheres sharing a vertex order: one with a fin (an edge in 3 faces), one
    with a second, separate component."""
    sphere = icosphere(1)
    V, F = sphere.vertices, sphere.faces
    a, b = F[0, 0], F[0, 1]
    fin = Shape(np.vstack([V, 1.5 * 0.5 * (V[a] + V[b])]), np.vstack([F, [[a, b, len(V)]]]))
    apart = Shape(np.vstack([V, V + 5.0]), np.vstack([F, F + len(V)]))
    folder.mkdir(parents=True)
    for name, shape in (("mesh052", fin), ("mesh053", apart), ("mesh054", sphere)):
        write_mesh(folder / f"{name}.off", shape)
        write_lines(folder / "corres" / f"{name}.vts", range(sphere.n_vertices))


def _inspect(capsys, root, *args):
    from shapebench.cli import main

    code = main(["datasets", "inspect", str(root), *args])
    return code, capsys.readouterr().out


def test_inspect_scape_release_with_split_folders(tmp_path, rng, capsys):
    write_scape_release(tmp_path, rng)
    code, out = _inspect(capsys, tmp_path, "--loader", "scape", "-o", "template_size=162",
                         "-o", 'mesh_dirs={"train": "shapes_train", "test": "shapes_test"}',
                         "-o", "gt_dir=corres", "-o", "split=folders", "-o", "progress=false")
    assert code == 0, out
    assert "mesh folders     shapes_train 4, shapes_test 6 (.off; from mesh_dirs)" in out
    assert "folder splits    train 4, test 6" in out
    assert "10 in " in out and "162 rows x 10" in out
    assert "index base found 1 (no 0 in any file); raw indices 1..162" in out
    assert "ground truth     vts, semantics dense, index_base 1" in out
    assert "splits           all 10, paper_train 10" in out and "train 4, val 0, test 6" in out
    assert "note" not in out
    # without the options: where it looked, and that it does not load
    code, out = _inspect(capsys, tmp_path, "--loader", "scape")
    assert code == 1 and "loads            NO: DatasetError" in out and "mesh_dirs" in out


def test_inspect_tosca_noniso_release(tmp_path, rng, capsys):
    write_noniso_release(tmp_path / "TOSCA_nonIsometric", rng)
    code, out = _inspect(capsys, tmp_path, "--loader", "tosca_r_noniso", "-o", "progress=false")
    assert code == 0, out
    assert "mesh folders     vtx_5k 5 (.off; guessed)" in out
    assert "no sampleID file" in out and "40 rows x 5" in out
    assert "templates        shared (5 shapes, 40 points)" in out
    assert "published 3 (3 cross-class)" in out and "test split 20" in out
    assert "symmetric map    5 of 5 shapes" in out


def test_inspect_faust_off_and_zero_based_folder(tmp_path, rng, capsys):
    write_faust_off(tmp_path / "faust")
    code, out = _inspect(capsys, tmp_path / "faust", "--loader", "faust", "-o", "split=ren",
                         "-o", "progress=false")
    assert code == 0, out
    assert "(.off; guessed)" in out and ".vts files       none found" in out
    assert "ground truth     identity" in out and "train 2, val 0, test 2" in out
    write_scape_release(tmp_path / "zero", rng, base=0)
    code, out = _inspect(capsys, tmp_path / "zero", "-o", "mesh_dirs=shapes_test",
                         "-o", "gt_dir=corres")
    assert code == 1
    assert "index base found 0 (a 0 appears); raw indices 0..161" in out
    assert "index 0 in a file read as 1-based" in out


def test_inspect_names_non_manifold_and_disconnected_meshes(tmp_path, capsys):
    write_nonmanifold_folder(tmp_path / "remeshed")
    code, out = _inspect(capsys, tmp_path / "remeshed", "-o", "index_base=0",
                         "-o", "progress=false")
    assert code == 0, out
    assert "non-manifold     mesh052 (1 edge in 3+ faces)" in out
    assert "note             split 'train' is empty: learned descriptors cannot be" in out
    assert "disconnected     mesh053 (2 components)" in out
    assert "fast marching falls back to the heat method" in out


# -- every layout of the issue, loaded by a configuration alone, through the runner --------
SMAL = ["cougar_01", "cougar_02", "dog_01", "hippo_01", "horse_01", "horse_02"]


def write_smal_subset(folder: Path, rng) -> dict[str, np.ndarray]:
    """``off/NAME.off``, ``corres/NAME.vts`` (0-based, every species' rows index the one
    SMAL template), ``train.txt``/``test.txt`` name lists."""
    template = icosphere(2)
    samples = np.sort(rng.choice(template.n_vertices, 50, replace=False))
    perms = {name: write_shuffled(folder / "off" / f"{name}.off",
                                  folder / "corres" / f"{name}.vts", template, i, rng, base=0,
                                  rows=samples)
             for i, name in enumerate(SMAL)}
    write_lines(folder / "train.txt", SMAL[:3])
    write_lines(folder / "test.txt", SMAL[3:])
    return perms


LAYOUTS_CONFIG = """
seed = 0
metrics = ["cmc", "roc", "geodesic_error"]
geodesic_method = "fmm"
max_queries = 60

[[datasets]]                      # SCAPE subset: shapes_train/, shapes_test/, corres/
name = "scape"
label = "scape_aniso"
root = "{scape}"
n_pairs = 2
[datasets.options]
gt_dir = "corres"
split = "folders"
template_size = 162               # the real SCAPE template: 12500 (the default)
mesh_dirs = {{ train = "shapes_train", test = "shapes_test" }}

[[datasets]]                      # SGA18 TOSCA_nonIsometric as released
name = "tosca_r_noniso"
root = "{data}"
n_pairs = 2

[[datasets]]                      # SMAL subset: off/, corres/ (0-based), name lists
name = "folder"
label = "smal"
root = "{smal}"
pairs = "all"
n_pairs = 3
geodesic_method = "heat"
[datasets.options]
name = "smal"
mesh_dirs = "off"
gt_dir = "corres"
index_base = 0
group_by = "prefix"
template = "shared"
splits = {{ train = "train.txt", test = "test.txt" }}

[[datasets]]                      # original FAUST registrations, as .off
name = "faust"
label = "faust_off"
root = "{faust}"
options = {{ split = "ren" }}
pairs = "all"
n_pairs = 2

[[descriptors]]
name = "hks"

[[matchers]]
name = "nn"
"""


def test_every_layout_loads_by_configuration_alone_and_runs(tmp_path, rng):
    from shapebench.evaluation.config import load_config
    from shapebench.evaluation.pair import load_dataset_spec
    from shapebench.run.runner import run_benchmark

    write_scape_release(tmp_path / "scape", rng)
    write_noniso_release(tmp_path / "data" / "TOSCA_nonIsometric", rng)
    smal = write_smal_subset(tmp_path / "smal", rng)
    write_faust_off(tmp_path / "faust")
    for folder in ("scape", "data", "smal", "faust"):  # read-only, as a shared data folder
        for path in (tmp_path / folder).rglob("*"):
            path.chmod(0o555 if path.is_dir() else 0o444)
    path = tmp_path / "layouts.toml"
    path.write_text(LAYOUTS_CONFIG.format(**{k: tmp_path / k for k in
                                             ("scape", "data", "smal", "faust")}))
    config = load_config(path)
    loaded = {spec.label: load_dataset_spec(spec) for spec in config.datasets}
    assert {k: len(v) for k, v in loaded.items()} == {"scape_aniso": 10, "tosca_r_noniso": 5,
                                                      "smal": 6, "faust_off": 4}
    assert loaded["smal"].splits["train"] == tuple(SMAL[:3])
    assert_ground_truth(loaded["smal"], smal, "hippo_01", "horse_02")  # cross-species
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    scored = results.scores[results.scores["metric"] == "mean_error"]
    assert set(scored["dataset"]) == {"scape_aniso", "tosca_r_noniso", "smal", "faust_off"}
    assert np.isfinite(scored["value"]).all()
    pairs = results.pairs[results.pairs["metric"] == "mean_error/geodesic_diameter"]
    noniso = pairs[pairs["dataset"] == "tosca_r_noniso"]
    assert len(noniso) and all(a.rstrip("0123456789") != b.rstrip("0123456789")
                               for a, b in zip(noniso["source"], noniso["target"], strict=True))
    smal_solvers = results.pairs.loc[results.pairs["dataset"] == "smal", "geodesic_solver"]
    assert smal_solvers[smal_solvers != ""].str.startswith("heat:").all()
    for path in tmp_path.rglob("*"):
        path.chmod(0o755 if path.is_dir() else 0o644)
