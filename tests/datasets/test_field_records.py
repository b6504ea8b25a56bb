"""One record per field benchmark (issue 34): ``datasets/benchmarks/<name>.toml`` holds its
loader, layout recognition, split, pair rule, published rows and field-table column, and
a benchmark is added with its record and its loader's module alone."""

from __future__ import annotations

import importlib

import pytest

from shapebench.datasets import field
from shapebench.datasets import registry as dataset_registry
from shapebench.datasets.field import BenchmarkRecordError, field_benchmarks, parse_record, records


def _callable(target: str):
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


def test_the_builtin_records_are_the_field_benchmarks_in_column_order():
    recs = records()
    assert list(recs) == ["faust_r", "faust_a", "scape_r", "scape_a", "shrec19_r", "smal_r",
                          "dt4d_h", "topkids"]
    assert [r.column for r in recs.values()] == sorted(r.column for r in recs.values())
    assert len({r.title for r in recs.values()}) == len(recs)
    assert field_benchmarks() == tuple(recs)


@pytest.mark.parametrize("name", sorted(records()))
def test_every_record_resolves_and_is_what_the_registry_serves(name):
    from shapebench.reports.published import check_published

    record = records()[name]
    assert callable(_callable(record.loader)) and callable(_callable(record.locate))
    if record.recognise:
        assert callable(_callable(record.recognise["test"]))
    entry = dataset_registry.get_entry(name)
    assert (entry.loader, entry.locate, entry.summary) == (record.loader, record.locate,
                                                            record.summary)
    assert record.split and record.pairs and record.folders
    frame = check_published([{**row, "benchmark": name} for row in record.published],
                            record.source)
    assert (frame["benchmark"] == name).all()


def test_a_malformed_record_names_its_file_and_key():
    with pytest.raises(BenchmarkRecordError, match="x.toml: missing .*loader"):
        parse_record('name = "a"\ntitle = "A"\ncolumn = 1\nfolders = []\nsummary = ""\n'
                     'locate = "m:f"\n', "x.toml")
    with pytest.raises(BenchmarkRecordError, match="x.toml: unknown keys \\['colour'\\]"):
        parse_record('colour = 1\n', "x.toml")
    with pytest.raises(BenchmarkRecordError, match="names a benchmark"):
        parse_record('name = "a"\ntitle = "A"\ncolumn = 1\nfolders = []\nsummary = ""\n'
                     'loader = "m:f"\nlocate = "m:g"\n'
                     'published = [{ method = "M", benchmark = "b" }]\n', "x.toml")


LOADER = '''
from pathlib import Path

from shapebench.datasets.synthetic import load_synthetic


def locate_toy_r(root=None):
    folder = Path(root or ".") / "TOY_r"
    return folder if folder.is_dir() else None


def load_toy_r(root=None, **options):
    return load_synthetic(preset="tiny", **options)
'''

RECORD = '''
name = "toy_r"
title = "TOY_r"
column = 9
folders = ["TOY_r"]
summary = "a toy benchmark added by a test"
loader = "toy_loader.py:load_toy_r"
locate = "toy_loader.py:locate_toy_r"
count = 3
split = "the synthetic set's"
pairs = "the synthetic set's"
published = [
''' + ('  { method = "Toy method", train = "toy_r", supervision = "unsupervised", '
       'protocol = "ulrssm", value = 2.5, source = "a test", grade = "P" },\n]\n')


def test_a_benchmark_is_added_with_its_record_and_loader_alone(tmp_path, monkeypatch):
    """Two files, nothing else: the registry loads it, the release layout is recognised by
    its folder name and its shape count, the published table has its rows, and the field
    table lists it as its last column."""
    from shapebench.datasets.recognise import recognise_benchmark
    from shapebench.datasets.registry import load_dataset
    from shapebench.reports.published import benchmarks_of, load_published

    records()  # the built-ins first
    monkeypatch.setattr(field, "_RECORDS", dict(field._RECORDS))
    monkeypatch.setattr(dataset_registry, "_REGISTRY", dict(dataset_registry._REGISTRY))
    (tmp_path / "toy_loader.py").write_text(LOADER)
    (tmp_path / "toy_r.toml").write_text(RECORD)

    assert dataset_registry.register_benchmark(tmp_path / "toy_r.toml") == "toy_r"
    record = records()["toy_r"]
    assert field_benchmarks()[-1] == "toy_r"
    assert load_dataset("toy_r").records  # the loader, from the file target
    assert dataset_registry.get_entry("toy_r").loader == record.loader

    release = tmp_path / "TOY_r"
    for sub in ("off", "corres"):
        (release / sub).mkdir(parents=True)
    for i in range(3):
        (release / "off" / f"s{i}.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    found = recognise_benchmark(release)
    assert (found.name, found.title) == ("toy_r", "TOY_r") and "TOY_r" in found.reason
    other = tmp_path / "elsewhere"
    (other / "off").mkdir(parents=True)
    (other / "corres").mkdir()
    for i in range(3):
        (other / "off" / f"s{i}.off").write_text((release / "off" / "s0.off").read_text())
    assert recognise_benchmark(other).name == "toy_r"  # by its shape count

    published = load_published()
    rows = published[published["benchmark"] == "toy_r"]
    assert list(rows["method"]) == ["Toy method"] and float(rows["value"].iloc[0]) == 2.5
    assert benchmarks_of("toy_r") == ["toy_r"]
