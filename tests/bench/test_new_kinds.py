"""From nothing to a ranked report in three commands, for each of the five kinds (issue 26).

``shapebench new KIND NAME`` (1), ``pip install -e NAME`` (2), ``shapebench run --config
NAME/example.toml`` (3): the plugin is found through its entry point and ranked beside a
built-in in the console table and the report. The install goes into a throw-away virtual
environment that sees this one's packages (the helper of ``tests/descriptors/
test_scaffold.py``); the shared environment never sees the plugins. Each template also
passes its kind's conformance suite (``shapebench check KIND``), without installing.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from shapebench.cli import main
from shapebench.kinds.conformance import check_component
from shapebench.kinds.scaffold import class_name_for, scaffold_component
from shapebench.kinds.table import KINDS, load_plugin

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "descriptors"))
from test_scaffold import _nested_venv, _run  # noqa: E402

KIND_NAMES = list(KINDS)


@pytest.mark.parametrize("kind", KIND_NAMES)
def test_every_template_conforms_without_installing(kind, tmp_path):
    name = f"tmpl_{kind}"
    root = scaffold_component(kind, name, tmp_path)
    files = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}
    assert files == {"README.md", "example.toml", f"{name}_pkg/__init__.py",
                     f"{name}_pkg/{kind}.py", "pyproject.toml", "tests/test_conformance.py"}
    for path in root.rglob("*"):
        if path.is_file():
            assert "$" not in path.read_text().replace("$SHAPEBENCH", ""), path
    found, component = load_plugin(f"{root / f'{name}_pkg' / f'{kind}.py'}:"
                                   f"{class_name_for(name, kind)}")
    assert found.name == kind  # the kind is read from the base class
    options = {"quick": True} if kind == "descriptor" else {}
    report = check_component(kind, component, **options)
    assert report.passed, report.format_table()


def test_new_refuses_bad_kinds_names_and_folders(tmp_path, capsys):
    assert main(["new", "matchr", "x", "--dir", str(tmp_path)]) == 2
    assert "Did you mean 'matcher'" in capsys.readouterr().err
    assert main(["new", "metric", "cmc", "--dir", str(tmp_path)]) == 2  # a built-in name
    assert main(["new", "method", "Bad-Name", "--dir", str(tmp_path)]) == 2
    assert main(["new", "matcher", "--learned", "m1", "--dir", str(tmp_path)]) == 2
    assert main(["new", "dataset", "d1", "--dir", str(tmp_path)]) == 0
    assert main(["new", "dataset", "d1", "--dir", str(tmp_path)]) == 2  # exists


@pytest.fixture(scope="module")
def venv_python(tmp_path_factory):
    return _nested_venv(tmp_path_factory.mktemp("kinds") / "venv")


@pytest.mark.slow
@pytest.mark.parametrize("kind", KIND_NAMES)
def test_scaffold_install_run_report(kind, venv_python, tmp_path):
    name = f"sbnew_{kind}"
    _run([venv_python, "-m", "shapebench", "new", kind, name, "--dir", str(tmp_path)])  # 1
    _run([venv_python, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
          "-e", str(tmp_path / name)])  # 2
    run = _run([venv_python, "-m", "shapebench", "run", "--config",
                str(tmp_path / name / "example.toml"), "--out", str(tmp_path / "run"),
                "--quiet"], cwd=tmp_path)  # 3
    ranked = {"descriptor": f"{name} + nn", "matcher": f"wks + {name}", "metric": "near hits",
              "method": f"{name}", "dataset": "wks + nn"}[kind]
    assert ranked in run.stdout, run.stdout
    report = tmp_path / "run" / "report" / "report.html"
    assert report.is_file()
    assert (name if kind != "metric" else "near hits") in report.read_text()
    listing = _run([venv_python, "-m", "shapebench", "list", kind]).stdout
    assert f"entry-point:shapebench-{name.replace('_', '-')}" in listing


def test_check_and_list_every_kind_by_name(capsys):
    assert main(["check", "metric", "cmc"]) == 0
    assert main(["check", "dataset", "synthetic", "--param", "preset='tiny'"]) == 0
    assert "PASSED" in capsys.readouterr().out
    assert main(["check", "metric", "cmcc"]) == 2  # an unknown name is bad input
    assert "Did you mean 'cmc'" in capsys.readouterr().err
    assert main(["check", "matcher", "nn+zoomot"]) == 2
    assert main(["list", "methods"]) == 0
    out = capsys.readouterr().out
    assert "rf" in out and "cn" in out
