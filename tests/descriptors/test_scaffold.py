"""``shapebench descriptors new``: the written plugin package works once pip-installed.

The install test builds a throw-away virtual environment that sees the running
interpreter's own site-packages (numpy, shapebench ... without downloading anything) and
installs the scaffolded packages there with ``pip install --no-deps --no-build-isolation
-e``; the shared environment is never modified.

``venv --system-site-packages`` is not enough for that: when the tests run in a virtual
environment (README's install), the nested one would see the *base* interpreter's
site-packages, not the environment the tests run in. So the nested environment gets a
``.pth`` file that adds every site-packages directory of the running interpreter with
``site.addsitedir`` (which also processes their ``.pth`` files: editable installs).
"""

from __future__ import annotations

import os
import site
import subprocess
import sys
import sysconfig

import numpy as np
import pytest

from shapebench.cli import main
from shapebench.descriptors.registry import registered_names
from shapebench.geometry.primitives import icosphere
from shapebench.kinds.scaffold import class_name_for, scaffold_component
from shapebench.kinds.testing import assert_conforms


def scaffold_plugin(name, directory, **kwargs):
    """The descriptor case of ``shapebench new`` (what ``descriptors new`` runs)."""
    return scaffold_component("descriptor", name, directory, **kwargs)


def test_scaffold_writes_the_package(tmp_path):
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    root = scaffold_plugin("my_desc", tmp_path)
    assert root == tmp_path / "my_desc"
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert files == ["README.md", "example.toml", "my_desc_pkg/__init__.py",
                     "my_desc_pkg/descriptor.py", "pyproject.toml", "tests/test_conformance.py"]
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    assert pyproject["project"]["name"] == "shapebench-my-desc"
    assert pyproject["project"]["entry-points"]["shapebench.descriptors"] == {
        "my_desc": "my_desc_pkg.descriptor:MyDescDescriptor"}
    for path in root.rglob("*.py"):
        compile(path.read_text(), str(path), "exec")  # no placeholders left, valid Python
        assert "$" not in path.read_text()


def test_scaffold_rejects_bad_names_and_existing_folders(tmp_path):
    for bad in ("My-Desc", "1desc", "class", "", "hks"):
        with pytest.raises(ValueError):
            scaffold_plugin(bad, tmp_path)
    scaffold_plugin("again", tmp_path)
    with pytest.raises(ValueError, match="already exists"):
        scaffold_plugin("again", tmp_path)
    scaffold_plugin("again", tmp_path, learned=True, force=True)
    assert "fit" in (tmp_path / "again" / "again_pkg" / "descriptor.py").read_text()


def test_class_names():
    assert class_name_for("my_desc") == "MyDescDescriptor"
    assert class_name_for("fancy_descriptor") == "FancyDescriptor"


def test_cli_new(tmp_path, capsys):
    assert main(["descriptors", "new", "cli_made", "--learned", "--dir", str(tmp_path)]) == 0
    assert "pip install -e" in capsys.readouterr().out
    assert (tmp_path / "cli_made" / "cli_made_pkg" / "descriptor.py").exists()
    assert main(["descriptors", "new", "cli_made", "--dir", str(tmp_path)]) == 2


@pytest.mark.parametrize("learned", [False, True])
def test_templates_conform_without_installing(tmp_path, monkeypatch, learned):
    name = "tmpl_learned" if learned else "tmpl_plain"
    scaffold_plugin(name, tmp_path, learned=learned)
    monkeypatch.syspath_prepend(str(tmp_path / name))
    module = __import__(f"{name}_pkg.descriptor", fromlist=["x"])
    cls = getattr(module, class_name_for(name))
    try:
        report = assert_conforms(cls, quick=True)
        assert not report["nearest_neighbour"].skipped  # both claim isometry invariance
        assert report["save_load"].skipped is (not learned)
    finally:
        for mod in [m for m in sys.modules if m.startswith(f"{name}_pkg")]:
            del sys.modules[mod]


def _run(args, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1",
           "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300, **kwargs)
    assert proc.returncode == 0, f"{args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


def _nested_venv(venv) -> str:
    """A venv at ``venv`` that sees this interpreter's packages; returns its python."""
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = str(venv / "bin" / "python")
    nested_site = _run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    outer = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()]
    if site.ENABLE_USER_SITE:
        outer.append(site.getusersitepackages())
    dirs = list(dict.fromkeys(d for d in outer if os.path.isdir(d)))
    line = "import site; " + "; ".join(f"site.addsitedir({d!r})" for d in dirs) + "\n"
    with open(os.path.join(nested_site.stdout.strip(), "_outer_env.pth"), "w") as f:
        f.write(line)
    return python


def test_nested_venv_sees_this_environment(tmp_path):
    """The helper works from a venv too (the README's install), not only a base python."""
    python = _nested_venv(tmp_path / "venv")
    proc = _run([python, "-c", "import shapebench, setuptools, pip; print(shapebench.__file__)"])
    import shapebench

    assert proc.stdout.strip() == shapebench.__file__


@pytest.mark.slow
def test_scaffold_install_list_check_compute(tmp_path):
    plain = scaffold_plugin("sbtoy_plain", tmp_path / "src")
    learned = scaffold_plugin("sbtoy_learned", tmp_path / "src", learned=True)
    python = _nested_venv(tmp_path / "venv")
    _run([python, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
          "-e", str(plain), "-e", str(learned)])

    listing = _run([python, "-m", "shapebench", "descriptors", "list"]).stdout
    rows = {line.split()[0]: line for line in listing.splitlines()[2:]}
    assert "entry-point:shapebench-sbtoy-plain" in rows["sbtoy_plain"]
    assert "entry-point:shapebench-sbtoy-learned" in rows["sbtoy_learned"]
    assert rows["sbtoy_plain"].rstrip().endswith("ok")
    assert rows["sbtoy_learned"].split()[2] == "yes"  # learned column

    for name in ("sbtoy_plain", "sbtoy_learned"):
        check = _run([python, "-m", "shapebench", "descriptors", "check", name, "--quick"])
        assert "PASSED" in check.stdout

    from shapebench.geometry.io import write_mesh

    mesh = tmp_path / "sphere.off"
    write_mesh(mesh, icosphere(3))
    out = tmp_path / "plain.npy"
    _run([python, "-m", "shapebench", "descriptors", "compute", "sbtoy_plain", str(mesh),
          "--out", str(out), "--param", "n_times=5"])
    X = np.load(out)
    assert X.shape == (642, 5) and X.dtype == np.float32 and np.isfinite(X).all()

    weights = tmp_path / "learned.weights"
    _run([python, "-c", "from shapebench.descriptors import make_descriptor; "
          "from shapebench.kinds.testing import default_test_data; "
          "data = default_test_data(quick=True); "
          "d = make_descriptor('sbtoy_learned', dim=4).fit(data.fit_shapes, "
          "data.fit_correspondences); "
          f"d.save({str(weights)!r})"])
    out = tmp_path / "learned.npy"
    _run([python, "-m", "shapebench", "descriptors", "compute", "sbtoy_learned", str(mesh),
          "--out", str(out), "--weights", str(weights)])
    assert np.load(out).shape == (642, 4)

    # The generated tests find the installed entry points (their conformance part runs
    # in test_templates_conform_without_installing).
    _run([python, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--import-mode=importlib",
          "-k", "registered", str(plain / "tests"), str(learned / "tests")], cwd=tmp_path)

    # The shared environment never saw the plugins.
    assert "sbtoy_plain" not in registered_names()
