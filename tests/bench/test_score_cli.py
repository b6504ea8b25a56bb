"""``shapebench score``: another codebase's maps scored like the harness's own."""

from __future__ import annotations

import shutil

import numpy as np
import scipy.io

from shapebench.cli import main
from shapebench.evaluation.config import config_from_dict
from shapebench.run.results import load_run
from shapebench.run.runner import make_plan, run_benchmark

PROTOCOLS = ["shapebench", "attentivefmaps", "ulrssm"]
TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "pairs": "all", "n_pairs": 4}


def _score(folder, out, *extra):
    return main(["score", str(folder), "--dataset", "synthetic", "--option", "preset=tiny",
                 *[a for p in PROTOCOLS for a in ("--protocol", p)], "--n-pairs", "4",
                 "--max-queries", "100", "--out", str(out), "--quiet", *extra])


def _means(results):
    s = results.scores
    s = s[(s["metric"] == "mean_error") & (s["normalization"] != "geodesic_diameter")]
    return dict(zip(s["protocol"], s["value"], strict=True))


def test_rescoring_exported_maps_gives_the_same_numbers(exported, tmp_path, capsys):
    run, folder = exported
    assert _score(folder, tmp_path / "score") == 0
    printed = capsys.readouterr().out
    assert "attentivefmaps: mean geodesic error" in printed and "(12 of 12 pairs)" in printed
    ours = _means(run)
    assert set(ours) == set(PROTOCOLS)
    assert _means(load_run(tmp_path / "score")) == ours


def test_txt_one_based_reverse_and_mat_files(exported, tmp_path):
    run, folder = exported
    txt, mat = tmp_path / "txt", tmp_path / "mat"
    txt.mkdir(), mat.mkdir()
    for path in folder.glob("*.npy"):
        source, target = path.stem.split("-")
        point_map = np.load(path)
        # reverse: the file TARGET-SOURCE holds the map SOURCE -> TARGET, 1-based
        np.savetxt(txt / f"{target}-{source}.txt", point_map + 1, fmt="%d")
        scipy.io.savemat(mat / f"{source}-{target}.mat", {"p2p": point_map[:, None]})
    assert _score(txt, tmp_path / "s1", "--index-base", "1", "--reverse") == 0
    assert _score(mat, tmp_path / "s2", "--format", "mat") == 0
    ours = _means(run)
    assert _means(load_run(tmp_path / "s1")) == ours == _means(load_run(tmp_path / "s2"))


def test_bad_maps_are_named_listed_and_the_others_scored(exported, tmp_path, capsys):
    run, folder = exported
    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    files = sorted(bad.glob("*.npy"))
    short, wild, gone = files[1], files[2], files[3]
    np.save(short, np.load(short)[:-2])
    m = np.load(wild)
    m[7] = 10**6
    np.save(wild, m)
    gone.unlink()
    np.save(bad / "nobody-human_s0_p1.npy", np.zeros(3, dtype=np.int64))
    assert _score(bad, tmp_path / "out") == 1
    printed = capsys.readouterr().out
    assert len(printed.splitlines()) <= 15  # the full list is in errors.parquet
    assert "problems (" in printed and str(tmp_path / "out" / "errors.parquet") in printed
    results = load_run(tmp_path / "out")
    messages = " ".join(results.errors["message"])
    assert short.name in messages and "its header declares an array of shape" in messages
    assert wild.name in messages and "row 8 holds 1000000" in messages
    assert gone.stem.replace("-", " -> ") in messages and "no map for the pair" in messages
    assert "nobody-human_s0_p1.npy: names no pair" in messages
    assert (results.errors["error_type"] == "MissingMap").any()
    s = results.scores
    scored = s[(s["metric"] == "pairs_scored") & (s["protocol"] == "ulrssm")].iloc[0]
    assert scored["value"] == scored["n"] - 3  # the three broken pairs only
    assert np.isfinite(_means(results)["ulrssm"])


def test_a_missing_folder_or_unknown_protocol_exits_2(tmp_path, capsys):
    assert main(["score", str(tmp_path / "nope"), "--dataset", "synthetic",
                 "--out", str(tmp_path / "o")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["score", str(tmp_path), "--dataset", "synthetic", "--protocol", "ulrsm",
                 "--out", str(tmp_path / "o")]) == 2
    assert "ulrssm" in capsys.readouterr().err


def test_functional_maps_in_the_harness_basis(exported, tmp_path):
    """``--format fmap``: C (k_source, k_target), the pull-back of SOURCE -> TARGET in the
    harness's spectra, converted by the nearest-neighbour step; the scores equal those of
    the point maps converted here with the same step."""
    from shapebench.evaluation.map_scoring import score_maps
    from shapebench.evaluation.pair import load_dataset_spec
    from shapebench.geometry.spectrum import compute_spectrum
    from shapebench.matching.zoomout import fmap_from_pointmap, pointmap_from_fmap

    run, folder = exported
    dataset = load_dataset_spec(config_from_dict({"datasets": [dict(TINY)],
                                                  "descriptors": ["wks"]}).datasets[0])
    fmaps, converted = tmp_path / "fmaps", {}
    fmaps.mkdir()
    for path in folder.glob("*.npy"):
        s, t = path.stem.split("-")
        ps, pt = compute_spectrum(dataset[s].shape), compute_spectrum(dataset[t].shape)
        C = fmap_from_pointmap(np.load(path), ps.evecs, pt.evecs, 30, 30, mass_source=ps.mass)
        np.save(fmaps / path.name, C)
        converted[(s, t)] = pointmap_from_fmap(C, ps.evecs[:, :30], pt.evecs[:, :30])
    assert _score(fmaps, tmp_path / "out", "--format", "fmap") == 0
    got = _means(load_run(tmp_path / "out"))
    for name in ("attentivefmaps", "ulrssm"):
        assert got[name] == score_maps(name, dataset, converted).value
    assert got["ulrssm"] != _means(run)["ulrssm"]  # the point maps were not read instead


def test_a_maps_cell_recomputes_when_a_map_file_changes(exported, tmp_path):
    """The ``maps`` method's cell id hashes the files' bytes: a run into the same folder
    after one map file changed (same size, same name) recomputes, and the score moves."""
    import os

    _, folder = exported
    maps = tmp_path / "maps"
    shutil.copytree(folder, maps)
    config = config_from_dict({"datasets": [dict(TINY)], "max_queries": 100,
                               "methods": [{"name": "maps", "params": {"folder": str(maps)}}],
                               "metrics": ["geodesic_error"], "protocols": PROTOCOLS})
    out = tmp_path / "run"
    first = _means(run_benchmark(config, out, progress=False))
    before = [c.cell_id for c in make_plan(config).cells]
    path = next(p for p in sorted(maps.glob("*.npy")) if len(set(p.stem.split("-"))) == 2)
    stat = path.stat()
    point_map = np.load(path)
    np.save(path, np.roll(point_map, 1))  # same length, same size on disk, another map
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # and the same mtime
    assert path.stat().st_size == stat.st_size
    after = [c.cell_id for c in make_plan(config).cells]
    assert after != before
    second = _means(run_benchmark(config, out, progress=False))
    assert set(second) == set(PROTOCOLS)
    assert second["ulrssm"] != first["ulrssm"]  # ulrssm scores every ordered pair
