"""The field's benchmarks by name (issue 25 item 2), each read from its release layout.

Every release here is written by the test from an icosahedron "template" whose shapes
are posed, vertex-shuffled copies (``perm``: vertex ``j`` of a written mesh is template
vertex ``perm[j]``), so a ground-truth pair ``(i, j)`` between A and B is right exactly
when ``perm_A[i] == perm_B[j]``. No real data is read, except in the last test (skipped
without ``SHAPEBENCH_DATA`` / ``../shared/data``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shapebench.cli import main
from shapebench.datasets import DatasetError, dataset_names, load_dataset
from shapebench.datasets.base import Dataset, MeshRecord
from shapebench.datasets.recognise import recognise_benchmark
from shapebench.datasets.registry import DatasetOptionError
from shapebench.geometry.io import write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape

TEMPLATE = icosphere(0)  # 12 vertices: a hundred shapes stay cheap
N = TEMPLATE.n_vertices
MIRROR = np.roll(np.arange(N), 1)  # a stand-in "left-right" template permutation


def posed(i: int) -> Shape:
    v = TEMPLATE.vertices
    return TEMPLATE.with_vertices(v * np.array([1.0 + 0.01 * i, 1.0, 1.0 - 0.005 * i])
                                  + 0.01 * np.sin(i + 3.0 * v[:, [1, 2, 0]]))


def write_lines(path: Path, values) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{int(v)}\n" for v in values))


def write_shape(mesh: Path, i: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """A posed, shuffled template at ``mesh``; returns ``(perm, inv)``."""
    perm = rng.permutation(N)
    mesh.parent.mkdir(parents=True, exist_ok=True)
    write_mesh(mesh, posed(i).permuted(perm))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(N)
    return perm, inv


def write_vts_release(folder: Path, names_by_dir: dict[str, list[str]], rng,
                      sym: bool = True, rows: dict[str, np.ndarray] | None = None
                      ) -> dict[str, np.ndarray]:
    """Meshes in ``folder/DIR/NAME.off``, ``corres/NAME.vts`` (1-based) and ``.sym.vts``.

    ``rows[name]``: the template vertices the shape's ``.vts`` rows stand for (default all
    in order). Returns each name's ``perm``.
    """
    perms = {}
    i = 0
    for sub, names in names_by_dir.items():
        for name in names:
            perm, inv = write_shape(folder / sub / f"{name}.off", i, rng)
            r = np.arange(N) if rows is None or name not in rows else rows[name]
            write_lines(folder / "corres" / f"{name}.vts", inv[r] + 1)
            if sym:
                write_lines(folder / "corres" / f"{name}.sym.vts", inv[MIRROR[r]] + 1)
            perms[name] = perm
            i += 1
    return perms


def assert_ground_truth(dataset, perms, a: str, b: str) -> None:
    gt = dataset.ground_truth(a, b)
    assert len(gt) > 0
    np.testing.assert_array_equal(perms[a][gt[:, 0]], perms[b][gt[:, 1]])


FAUST = [f"tr_reg_{i:03d}" for i in range(100)]


def faust_r_off(root: Path, rng) -> tuple[Path, dict]:
    folder = root / "FAUST_r"
    return folder, write_vts_release(folder, {"off": FAUST}, rng)


def faust_r_folders(root: Path, rng) -> tuple[Path, dict]:
    folder = root / "FAUST_r"
    return folder, write_vts_release(folder, {"shapes_train": FAUST[:80],
                                              "shapes_test": FAUST[80:]}, rng)


def faust_a(root: Path, rng) -> tuple[Path, dict]:
    folder = root / "FAUST_a"
    return folder, write_vts_release(folder, {"shapes_test": FAUST[80:]}, rng)


SCAPE = [f"mesh{i:03d}" for i in range(72) if i != 51]  # no SCAPE release has mesh051


def scape_r(root: Path, rng) -> tuple[Path, dict]:
    folder = root / "SCAPE_r"
    return folder, write_vts_release(folder, {"off": SCAPE}, rng, sym=False)


def scape_a(root: Path, rng) -> tuple[Path, dict]:
    """As DUO-FM publishes it: ``shapes_test/mesh052`` ... ``mesh071`` and ``corres/``."""
    folder = root / "SCAPE_a"
    return folder, write_vts_release(folder, {"shapes_test": SCAPE[51:]}, rng, sym=False)


SHREC_PAIRS = [(str(k), str(k + 1)) for k in range(1, 41)] + [("40", "1")]


def shrec19_r(root: Path, rng) -> tuple[Path, dict]:
    """41 shapes ``1`` ... ``41``; ``A_B.map``: for each vertex of A the vertex of B."""
    folder = root / "SHREC19_r"
    perms, invs = {}, {}
    for k in range(1, 42):
        perms[str(k)], invs[str(k)] = write_shape(folder / "off" / f"{k}.off", k, rng)
    for a, b in SHREC_PAIRS:
        write_lines(folder / "corres" / f"{a}_{b}.map", invs[b][perms[a]] + 1)
    return folder, perms


SMAL = {"train_cat.txt": ["cougar", "Davis_cow_00000", "dog2"],
        "test_cat.txt": ["hippos", "muybridge_071_04"],
        "train.txt": ["cougar", "dog2", "hippos"], "test.txt": ["Davis_cow_00000", "muybridge_071_04"]}


def smal_r(root: Path, rng) -> tuple[Path, dict]:
    folder = root / "SMAL_r"
    names = sorted({n for members in SMAL.values() for n in members})
    perms = write_vts_release(folder, {"off": names}, rng, sym=False)
    for file, members in SMAL.items():
        (folder / file).write_text("".join(f"{m}\n" for m in members))
    return folder, perms


DT4D_TRAIN = ["crypto/c0", "mousey/m0", "pumpkinhulk/p0"]
DT4D_TEST = ["crypto/c1", "crypto/c2", "mousey/m1", "mousey/m2", "pumpkinhulk/p1"]


def dt4d_h(root: Path, rng) -> tuple[Path, dict]:
    """Per-class folders; mousey's template rows are a permutation of crypto's, and
    ``crypto_mousey.vts`` maps each crypto template point to its mousey point."""
    folder = root / "DT4D_r"
    mousey_rows = rng.permutation(N)
    rows = {n: mousey_rows for n in DT4D_TRAIN + DT4D_TEST if n.startswith("mousey")}
    perms = write_vts_release(folder, {"off": DT4D_TRAIN + DT4D_TEST}, rng, sym=False,
                              rows=rows)
    position = np.empty(N, dtype=int)
    position[mousey_rows] = np.arange(N)
    write_lines(folder / "corres" / "cross_category_corres" / "crypto_mousey.vts", position + 1)
    write_lines(folder / "corres" / "cross_category_corres" / "crypto_pumpkinhulk.vts",
                np.arange(N) + 1)
    (folder / "train.txt").write_text("".join(f"{n}\n" for n in DT4D_TRAIN))
    (folder / "test.txt").write_text("".join(f"{n}\n" for n in DT4D_TEST))
    return folder, perms


KIDS = [f"kid{i:02d}" for i in range(5)]


def topkids(root: Path, rng) -> tuple[Path, dict]:
    """``corres/kidXX.vts``: for each vertex of kidXX, the vertex of kid00."""
    folder = root / "TOPKIDS"
    perms, invs = {}, {}
    for i, name in enumerate(KIDS):
        perms[name], invs[name] = write_shape(folder / "off" / f"{name}.off", i, rng)
    for name in KIDS[1:]:
        write_lines(folder / "corres" / f"kid00_{name}.vts", invs["kid00"][perms[name]] + 1)
    return folder, perms


LAYOUTS = {"faust_r": faust_r_off, "faust_r (folders)": faust_r_folders, "faust_a": faust_a,
           "scape_r": scape_r, "scape_a": scape_a, "shrec19_r": shrec19_r, "smal_r": smal_r,
           "dt4d_h": dt4d_h, "topkids": topkids}


def load(name: str, folder: Path, **options) -> Dataset:
    return load_dataset(name, root=folder, progress=False, **options)


@pytest.fixture
def rng():
    return np.random.default_rng(25)


# -- FAUST_r in the ULRSSM-family release --------------------------------------------------
@pytest.mark.parametrize("layout", [faust_r_off, faust_r_folders])
def test_faust_r_release_splits_pairs_and_ground_truth(tmp_path, rng, layout):
    folder, perms = layout(tmp_path, rng)
    dataset = load("faust_r", tmp_path, split="ren")  # found under its published name
    assert dataset.root == str(folder) and len(dataset) == 100
    assert dataset.split("train")[0].name == "tr_reg_000" and len(dataset.splits["train"]) == 80
    assert dataset.test_shapes == FAUST[80:]
    assert dataset.test_pairs == () and dataset.info["layout"] == "release"
    # the protocols' pair rules over the 20 test shapes
    assert len(dataset.pairs(mode="ordered_with_self")) == 400
    assert dataset.pairs(mode="ordered_with_self")[:2] == [(FAUST[80], FAUST[80]),
                                                           (FAUST[80], FAUST[81])]
    assert len(dataset.pairs(mode="unordered")) == 190
    assert dataset.pairs(mode="ordered") == dataset.pairs(mode="all")
    assert len(dataset.pairs(mode="ordered")) == 380
    assert_ground_truth(dataset, perms, "tr_reg_080", "tr_reg_093")
    sym = dataset.ground_truth("tr_reg_080", "tr_reg_093", symmetric=True)
    np.testing.assert_array_equal(MIRROR[perms["tr_reg_080"][sym[:, 0]]],
                                  perms["tr_reg_093"][sym[:, 1]])
    # the default split stays the harness's "paper" one (70/10/20): same 20 test shapes
    default = load("faust_r", folder)
    assert len(default.splits["train"]) == 70 and default.test_shapes == FAUST[80:]


def test_faust_r_release_with_the_wrong_count_names_it(tmp_path, rng):
    folder = tmp_path / "FAUST_r"
    write_vts_release(folder, {"off": FAUST[:99]}, rng)
    with pytest.raises(DatasetError, match="no folder with"):
        load("faust_r", folder)


# -- the probe: a FAUST_a release given to faust_r ----------------------------------
def test_faust_r_refuses_mesh_dirs_in_one_line_naming_faust_a(tmp_path, rng):
    folder, _ = faust_a(tmp_path, rng)
    with pytest.raises(DatasetOptionError) as info:
        load_dataset("faust_r", root=folder, mesh_dirs="shapes_test")
    message = str(info.value)
    assert "\n" not in message
    assert "unknown option 'mesh_dirs'" in message
    assert "its options are root, split, index_base" in message
    assert "looks like a FAUST_a release: load it as 'faust_a'" in message


def test_cli_shows_the_option_error_without_a_traceback(tmp_path, rng, capsys):
    folder, _ = faust_a(tmp_path, rng)
    code = main(["datasets", "info", "faust_r", "--data-root", str(folder),
                 "-o", "mesh_dirs=shapes_test"])
    err = capsys.readouterr().err
    assert code == 2
    assert "Traceback" not in err and err.count("\n") == 1
    assert "unknown option 'mesh_dirs'" in err and "'faust_a'" in err


@pytest.mark.parametrize("name", dataset_names())
def test_every_loader_refuses_an_unknown_option_with_its_options(tmp_path, name):
    with pytest.raises(DatasetOptionError, match=r"unknown option 'progres'; its options are "
                                                 r"root, .*Did you mean 'progress'\?|"
                                                 r"unknown option 'progres'; its options are "
                                                 r"root, .*"):
        load_dataset(name, root=tmp_path, progres=False)


def test_a_misspelt_option_gets_a_did_you_mean(tmp_path, rng):
    folder, _ = faust_a(tmp_path, rng)
    with pytest.raises(DatasetOptionError, match=r"unknown option 'splt'.*Did you mean 'split'\?"):
        load("faust_a", folder, splt="all")


# -- FAUST_a, SCAPE_r, SCAPE_a ----------------------------------------------------------------
def test_faust_a_release_is_all_test(tmp_path, rng):
    folder, perms = faust_a(tmp_path, rng)
    dataset = load("faust_a", tmp_path)
    assert dataset.test_shapes == FAUST[80:] and dataset.splits["train"] == ()
    assert dataset.info["published_split"] == "folders"
    assert all(r.symmetric_to_vertex is not None for r in dataset)
    assert_ground_truth(dataset, perms, "tr_reg_081", "tr_reg_099")


def test_scape_r_is_51_train_20_test_by_file_order(tmp_path, rng):
    folder, perms = scape_r(tmp_path, rng)
    dataset = load("scape_r", folder)
    assert list(dataset.splits["train"]) == SCAPE[:51] and dataset.test_shapes == SCAPE[51:]
    assert len(dataset.pairs(mode="ordered_with_self")) == 400
    assert dataset.test_shapes[0] == "mesh052" and dataset.splits["train"][-1] == "mesh050"
    assert_ground_truth(dataset, perms, "mesh052", "mesh071")
    assert load("scape_r", folder, split="all").test_shapes == SCAPE


def test_scape_r_with_another_count_is_an_error_naming_it(tmp_path, rng):
    folder = tmp_path / "SCAPE_r"
    write_vts_release(folder, {"off": SCAPE[:70]}, rng, sym=False)
    with pytest.raises(DatasetError, match="70 shapes, but the published split"):
        load("scape_r", folder)
    assert len(load("scape_r", folder, split="all").test_shapes) == 70
    with pytest.raises(ValueError, match=r"unknown split 'paper'; choose one of \['all', "
                                         r"'published'\]"):
        load("scape_r", folder, split="paper")


def test_scape_a_release(tmp_path, rng):
    folder, perms = scape_a(tmp_path, rng)
    dataset = load("scape_a", folder)
    assert dataset.test_shapes == SCAPE[51:] and dataset.splits["train"] == ()
    assert len(dataset.pairs(mode="unordered")) == 190
    assert_ground_truth(dataset, perms, "mesh052", "mesh071")


# -- SHREC'19_r: .map pairs, partial shape 40 excluded ------------------------------------------
def test_shrec19_r_reads_map_pairs_and_excludes_shape_40(tmp_path, rng):
    folder, perms = shrec19_r(tmp_path, rng)
    dataset = load("shrec19_r", folder)
    kept = [p for p in SHREC_PAIRS if "40" not in p]
    assert list(dataset.test_pairs) == kept  # natural order, (A, B) as the files name them
    assert dataset.info["map_files"] == 41 and dataset.info["excluded_pairs"] == 3
    assert dataset.info["published_pairs"] == 38 and dataset.info["excluded"] == ["40"]
    assert "partial" in dataset.info["excluded_reason"]
    assert "40" in dataset and "40" not in dataset.test_shapes and len(dataset.test_shapes) == 40
    for a, b in kept[:5] + kept[-3:]:
        gt = dataset.ground_truth(a, b)
        assert len(gt) == N
        np.testing.assert_array_equal(perms[a][gt[:, 0]], perms[b][gt[:, 1]])
    assert dataset.pair_scope == "linked" and not dataset.has_ground_truth("2", "1")
    assert dataset.pairs(mode="published") == kept
    assert dataset.pairs(mode="ordered") == kept  # the linked pairs among the test shapes
    every = load("shrec19_r", folder, exclude=())
    assert len(every.test_pairs) == 41 and every.info["excluded_pairs"] == 0
    assert load("shrec19_r", folder, exclude="1").info["excluded_pairs"] == 2
    with pytest.raises(ValueError, match=r"exclude names shapes the release does not have: "
                                         r"\['99'\]"):
        load("shrec19_r", folder, exclude=["99"])


def test_shrec19_map_of_the_wrong_length_names_the_file(tmp_path, rng):
    folder, _ = shrec19_r(tmp_path, rng)
    write_lines(folder / "corres" / "3_4.map", np.arange(N - 1) + 1)
    with pytest.raises(DatasetError, match=r"3_4\.map: 11 rows, expected 12"):
        load("shrec19_r", folder)


# -- SMAL_r: two split files, by name ----------------------------------------------------------
def test_smal_r_split_files_by_name(tmp_path, rng):
    folder, perms = smal_r(tmp_path, rng)
    cat = load("smal_r", folder)
    assert cat.info["split_files"] == ["train_cat.txt", "test_cat.txt"]
    assert list(cat.splits["train"]) == SMAL["train_cat.txt"]
    assert cat.test_shapes == SMAL["test_cat.txt"]
    plain = load("smal_r", folder, split="plain")
    assert list(plain.splits["train"]) == SMAL["train.txt"]
    assert plain.test_shapes == SMAL["test.txt"]
    assert plain.splits["cat_test"] == cat.splits["test"]  # both are named splits
    assert cat.info["split"] == "cat" and plain.info["split"] == "plain"
    assert_ground_truth(cat, perms, "hippos", "muybridge_071_04")  # one SMAL template
    assert_ground_truth(cat, perms, "cougar", "hippos")
    with pytest.raises(ValueError, match=r"unknown split 'category'; choose one of \['auto', "
                                         r"'cat', 'plain', 'folders'\]"):
        load("smal_r", folder, split="category")
    with pytest.raises(DatasetError, match=r"no split 'folders' \(found: \['cat', 'plain'\]\)"):
        load("smal_r", folder, split="folders")


def test_smal_r_split_by_folders_as_duo_fm_ships_it(tmp_path, rng):
    folder = tmp_path / "SMAL_r"
    perms = write_vts_release(folder, {"shapes_train": ["cougar", "dog2", "hippos"],
                                       "shapes_test": ["Davis_cow_00000", "fox"]}, rng)
    dataset = load("smal_r", tmp_path)
    assert dataset.info["split"] == "folders" and dataset.test_shapes == ["Davis_cow_00000", "fox"]
    assert list(dataset.splits["train"]) == ["cougar", "dog2", "hippos"]
    assert_ground_truth(dataset, perms, "fox", "cougar")
    assert recognise_benchmark(folder).name == "smal_r"


def test_smal_r_missing_split_file_is_named(tmp_path, rng):
    folder, _ = smal_r(tmp_path, rng)
    (folder / "test_cat.txt").unlink()
    with pytest.raises(DatasetError, match="split 'cat' needs train_cat.txt and test_cat.txt; "
                                           "missing test_cat.txt"):
        load("smal_r", folder, split="cat")
    assert load("smal_r", folder).info["split"] == "plain"  # auto: the split present
    assert load("smal_r", folder, split="plain").test_shapes == SMAL["test.txt"]


# -- DT4D-H: per-class folders, intra and inter pairs ------------------------------------------
def test_dt4d_h_intra_and_inter_class(tmp_path, rng):
    folder, perms = dt4d_h(tmp_path, rng)
    intra = load("dt4d_h", folder)
    assert "pumpkinhulk/p1" not in intra and intra.info["excluded_classes"] == ["pumpkinhulk"]
    assert intra.test_shapes == ["crypto/c1", "crypto/c2", "mousey/m1", "mousey/m2"]
    assert intra.test_pairs == () and intra.pair_scope == "template"
    assert intra.pairs(mode="ordered") == [("crypto/c1", "crypto/c2"), ("crypto/c2", "crypto/c1"),
                                           ("mousey/m1", "mousey/m2"), ("mousey/m2", "mousey/m1")]
    assert len(intra.pairs(mode="ordered_with_self")) == 8  # ULRSSM's rule, within classes
    assert len(intra.pairs(mode="unordered")) == 2  # AttentiveFMaps' rule
    assert_ground_truth(intra, perms, "mousey/m1", "mousey/m2")
    inter = load("dt4d_h", folder, pairs="inter")
    assert inter.test_pairs == (("crypto/c1", "mousey/m1"), ("crypto/c1", "mousey/m2"),
                                ("crypto/c2", "mousey/m1"), ("crypto/c2", "mousey/m2"))
    assert inter.pairs(mode="published") == list(inter.test_pairs)
    assert inter.pairs(mode="ordered") == list(inter.test_pairs)
    assert inter.info["linked_classes"] == 1  # crypto_pumpkinhulk is skipped with its class
    for a, b in inter.test_pairs:
        assert_ground_truth(inter, perms, a, b)
    with pytest.raises(ValueError, match=r"unknown pairs 'cross'; choose one of \['intra', "
                                         r"'inter'\]"):
        load("dt4d_h", folder, pairs="cross")


def test_dt4d_cross_file_out_of_range_is_named(tmp_path, rng):
    folder, _ = dt4d_h(tmp_path, rng)
    write_lines(folder / "corres" / "cross_category_corres" / "crypto_mousey.vts",
                np.full(N, N + 1))
    with pytest.raises(DatasetError, match=r"crypto_mousey\.vts, line 1: index 13 is out of "
                                           r"range"):
        load("dt4d_h", folder)


# -- TOPKIDS: kid00 -> kidXX ------------------------------------------------------------------
def test_topkids_pairs_the_first_kid_with_each_other(tmp_path, rng):
    folder, perms = topkids(tmp_path, rng)
    dataset = load("topkids", folder)
    assert dataset.test_pairs == tuple(("kid00", k) for k in KIDS[1:])
    for a, b in dataset.test_pairs:
        assert_ground_truth(dataset, perms, a, b)
    assert dataset.splits["train"] == () and dataset.test_shapes == KIDS


def test_topkids_file_naming_another_kid_is_an_error(tmp_path, rng):
    folder, _ = topkids(tmp_path, rng)
    (folder / "corres" / "kid00_kid01.vts").rename(folder / "corres" / "kid00_kid09.vts")
    with pytest.raises(DatasetError, match=r"kid00_kid02\.vts: its name ends in 2 but it is "
                                           r"file 1 in order, which pairs kid00 with kid01"):
        load("topkids", folder)


# -- inspect names the benchmark; list finds them ----------------------------------------------
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_inspect_names_the_benchmark(tmp_path, rng, capsys, layout):
    folder, _ = LAYOUTS[layout](tmp_path, rng)
    name = layout.split()[0]
    found = recognise_benchmark(folder)
    assert found is not None and found.name == name
    code = main(["datasets", "inspect", str(folder), "-o", "progress=false"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"(loader {name})" in out  # no --loader: the benchmark it recognises
    assert f"  benchmark        {name} (" in out and "  loads            yes" in out


def test_inspect_recognises_by_layout_without_the_folder_name(tmp_path, rng, capsys):
    folder, _ = faust_r_off(tmp_path, rng)
    renamed = folder.rename(tmp_path / "humans")
    assert recognise_benchmark(renamed).reason.endswith("with 100 shapes")
    folder, _ = shrec19_r(tmp_path, rng)
    assert recognise_benchmark(folder.rename(tmp_path / "x")).name == "shrec19_r"
    code = main(["datasets", "inspect", str(tmp_path / "x")])  # loads as what it recognises
    out = capsys.readouterr().out
    assert code == 0 and "(loader shrec19_r)" in out and "benchmark        shrec19_r" in out
    assert "published 38" in out
    main(["datasets", "inspect", str(tmp_path / "x"), "--loader", "folder"])
    out = capsys.readouterr().out
    assert "this folder is the SHREC19_r release: load it with --loader shrec19_r" in out
    assert recognise_benchmark(tmp_path) is None
    main(["datasets", "inspect", str(tmp_path)])  # nothing recognised: the folder loader
    assert "(loader folder)" in capsys.readouterr().out


def test_datasets_list_shows_the_benchmarks_found(tmp_path, rng, capsys):
    for layout in ("faust_a", "scape_r", "shrec19_r", "smal_r", "dt4d_h", "topkids"):
        LAYOUTS[layout](tmp_path, rng)
    assert main(["datasets", "list", "--data-root", str(tmp_path), "--json"]) == 0
    import json

    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    for name in ("faust_a", "scape_r", "shrec19_r", "smal_r", "dt4d_h", "topkids"):
        assert rows[name]["found"], rows[name]
        assert Path(rows[name]["path"]).parent == tmp_path
    for name in ("faust_r", "scape_a"):
        assert not rows[name]["found"]
    assert main(["datasets", "list", "--data-root", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "shrec19_r" in text and "407 of 430" in text


# -- the Dataset's linked ground truth ---------------------------------------------------------
def test_dataset_rejects_a_test_pair_without_a_link():
    shape = posed(0)
    records = [MeshRecord(n, shape, np.arange(N), template=n) for n in ("a", "b")]
    with pytest.raises(DatasetError, match="share no ground truth"):
        Dataset("d", records, {"test": ("a", "b")}, test_pairs=[("a", "b")])
    link = np.stack([np.arange(N), np.arange(N)[::-1]], axis=1)
    linked = Dataset("d", records, {"test": ("a", "b")}, test_pairs=[("a", "b")],
                     template_links={("a", "b"): link}, pair_scope="linked")
    np.testing.assert_array_equal(linked.ground_truth("a", "b"), link)
    with pytest.raises(DatasetError, match="share no ground truth"):
        linked.ground_truth("b", "a")
    assert linked.pairs(mode="unordered") == [("a", "b")]
    with pytest.raises(ValueError, match="pair_scope must be one of"):
        Dataset("d", records, {"test": ()}, pair_scope="every")


# -- real data: the SGA18 release still loads as faust_r ---------------------------------------
@pytest.mark.realdata
def test_sga18_faust_r_is_recognised_and_refuses_layout_options(data_root):
    folder = data_root / "SGA18" / "FAUST"
    found = recognise_benchmark(folder)
    assert found is not None and found.name == "faust_r" and "SGA18" in found.reason
    with pytest.raises(DatasetOptionError, match="unknown option 'mesh_dirs'"):
        load_dataset("faust_r", root=data_root, mesh_dirs="vtx_5k")
    dataset = load_dataset("faust_r", root=data_root, progress=False)
    assert len(dataset) == 100 and len(dataset.test_pairs) == 300
    assert dataset.test_shapes == FAUST[80:] and "layout" not in dataset.info


# -- DT4D-H maps out and in: CLASS/SHAPE names in map file names -------------------------------
def test_dt4d_h_export_maps_round_trip_through_score(tmp_path, rng):
    """``--export-maps`` writes ``crypto/c1 -> crypto/c2`` as ``crypto__c1-crypto__c2.npy``
    (:func:`shapebench.evaluation.map_files.pair_stem`) and ``shapebench score`` reads those files back
    to the same numbers, for intra- and inter-class pairs."""

    from shapebench.evaluation.config import config_from_dict
    from shapebench.evaluation.stages import maps_dir
    from shapebench.run.results import load_run
    from shapebench.run.runner import make_plan, run_benchmark

    folder, _ = dt4d_h(tmp_path, rng)
    # shapebench and chen2018 score the entry's pairs (inter: across classes, by the link)
    protocols = ["shapebench", "ulrssm", "attentivefmaps", "chen2018"]
    for pairs in ("intra", "inter"):
        config = config_from_dict({
            "datasets": [{"name": "dt4d_h", "root": str(folder), "options": {"pairs": pairs},
                          "pairs": "published"}],
            "descriptors": ["xyz"], "matchers": ["nn"], "metrics": ["geodesic_error"],
            "max_queries": 100, "protocols": protocols, "export_maps": True})
        run = run_benchmark(config, tmp_path / f"run-{pairs}", progress=False)
        assert run.errors.empty, run.errors["message"].tolist()
        cell = next(c for c in make_plan(config).cells if c.kind == "match")
        maps = maps_dir(run.path, cell.cell_id, cell.provenance)
        names = sorted(p.name for p in maps.glob("*.npy"))
        if pairs == "intra":
            assert "crypto__c1-crypto__c2.npy" in names
        else:
            assert "crypto__c1-mousey__m2.npy" in names
        assert not [p for p in maps.rglob("*") if p.is_dir()]  # one flat folder
        out = tmp_path / f"score-{pairs}"
        code = main(["score", str(maps), "--dataset", "dt4d_h", "--data-root", str(folder),
                     "--option", f"pairs={pairs}", "--pairs", "published",
                     "--max-queries", "100", *[a for p in protocols for a in ("--protocol", p)],
                     "--out", str(out), "--quiet"])
        assert code == 0
        mine, theirs = run.scores, load_run(out).scores

        def means(s):
            s = s[(s["metric"] == "mean_error") & ((s["protocol"] != "shapebench")
                                                  | (s["normalization"] == "sqrt_area"))]
            return dict(zip(s["protocol"], s["value"], strict=True))

        assert set(means(mine)) == set(protocols)
        assert means(theirs) == means(mine)
