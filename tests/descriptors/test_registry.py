"""The descriptor registry (built-ins, entry points, ad hoc targets) and its CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from shapebench.cli import main
from shapebench.descriptors import registry
from shapebench.descriptors.base import Descriptor, DescriptorInfo
from shapebench.descriptors.registry import (
    BUILTINS,
    DescriptorLoadError,
    MissingRequirementError,
    UnknownDescriptorError,
    get_descriptor_class,
    list_descriptors,
    make_descriptor,
    register_descriptor,
    unregister_descriptor,
)
from shapebench.geometry.primitives import icosphere

PLUGIN_SOURCE = textwrap.dedent('''
    import numpy as np
    from shapebench.descriptors.base import Descriptor, DescriptorInfo

    class PlugDescriptor(Descriptor):
        """Distance to the centroid, scaled: rigid and permutation safe."""
        info = DescriptorInfo(name="plugdesc", kind="baseline", invariances=("rigid",))

        def __init__(self, power: float = 1.0):
            self.power = power

        def _compute(self, shape):
            v = shape.vertices - shape.vertices.mean(axis=0)
            return (np.linalg.norm(v, axis=1) ** self.power)[:, None]

    class IndexFeature(PlugDescriptor):
        """Broken: depends on the vertex order."""
        info = DescriptorInfo(name="indexfeature", invariances=("rigid",))

        def _compute(self, shape):
            return np.arange(shape.n_vertices, dtype=float)[:, None]

    class NotADescriptor:
        pass
''')


class _Needy(Descriptor):
    info = DescriptorInfo(name="needy", requires=("shapebench_no_such_package_xyz",))

    def __init__(self) -> None:
        pass

    def _compute(self, shape):
        return shape.vertices


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    """A module ``sb_test_plugin`` on sys.path defining PlugDescriptor."""
    (tmp_path / "sb_test_plugin.py").write_text(PLUGIN_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("sb_test_plugin", None)


@pytest.fixture
def clean_ad_hoc():
    before = dict(registry._AD_HOC)
    yield
    registry._AD_HOC.clear()
    registry._AD_HOC.update(before)


def test_import_shapebench_and_list_import_no_torch():
    code = ("import sys, shapebench, shapebench.descriptors.registry as r; r.list_descriptors(); "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "assert not [m for m in sys.modules if m.startswith('shapebench.descriptors.') "
            "and m not in ('shapebench.descriptors.base', 'shapebench.descriptors.registry')]")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_every_builtin_is_listed_with_its_target():
    entries = {e.name: e for e in list_descriptors()}
    for name, target in BUILTINS.items():
        assert entries[name].origin == "builtin"
        assert entries[name].target == target
    assert [e.name for e in list_descriptors()] == sorted(entries)


def test_available_builtins_load_as_descriptor_classes():
    for entry in list_descriptors(load=True):
        if entry.origin == "builtin" and entry.available:
            cls = get_descriptor_class(entry.name)
            assert issubclass(cls, Descriptor)
            assert entry.info is cls.info


def test_missing_module_is_listed_as_unavailable_not_a_crash(monkeypatch):
    monkeypatch.setitem(BUILTINS, "ghost", "shapebench.descriptors.no_such_module:Ghost")
    entry = {e.name: e for e in list_descriptors(load=True)}["ghost"]
    assert not entry.available
    assert "not found" in entry.problem
    with pytest.raises(DescriptorLoadError, match="no_such_module"):
        get_descriptor_class("ghost")


def test_empty_namespace_folder_is_not_a_module(tmp_path, monkeypatch):
    (tmp_path / "sb_empty_ns").mkdir()
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(BUILTINS, "ghost", "sb_empty_ns:Ghost")
    entry = {e.name: e for e in list_descriptors()}["ghost"]
    assert not entry.available and "not found" in entry.problem


def test_known_requirement_missing_says_what_to_install(monkeypatch):
    monkeypatch.setitem(BUILTINS, "ghost", "shapebench.descriptors.baselines:XYZ")
    monkeypatch.setitem(registry.BUILTIN_REQUIRES, "ghost", ("sklearn", "sb_missing_pkg_q"))
    entry = {e.name: e for e in list_descriptors()}["ghost"]
    assert not entry.available
    assert entry.missing == ("sb_missing_pkg_q",)  # sklearn is installed
    assert "pip install sb_missing_pkg_q" in entry.problem
    with pytest.raises(MissingRequirementError, match="pip install sb_missing_pkg_q"):
        make_descriptor("ghost")


def test_declared_requires_missing_raises_with_pip_hint(clean_ad_hoc):
    register_descriptor("needy", _Needy)
    with pytest.raises(MissingRequirementError) as err:
        make_descriptor("needy")
    assert isinstance(err.value, ImportError)
    assert "pip install shapebench_no_such_package_xyz" in str(err.value)
    entry = {e.name: e for e in list_descriptors(load=True)}["needy"]
    assert not entry.available and entry.missing == ("shapebench_no_such_package_xyz",)
    # info is still readable without the requirement
    assert get_descriptor_class("needy", check_requirements=False) is _Needy


def test_module_importing_a_missing_package_raises_missing_requirement(tmp_path, monkeypatch):
    (tmp_path / "sb_needs_pkg.py").write_text("import sklearn_is_not_this_name_zz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(MissingRequirementError, match="pip install sklearn_is_not_this_name_zz"):
        get_descriptor_class("sb_needs_pkg:Anything")


def test_pip_names():
    assert registry.pip_name("sklearn") == "scikit-learn"
    assert registry.pip_name("torch.nn") == "torch"
    assert registry.pip_name("potpourri3d") == "potpourri3d"


def test_unknown_name_suggests_close_matches():
    with pytest.raises(UnknownDescriptorError) as err:
        make_descriptor("hsk")
    assert isinstance(err.value, KeyError)
    assert "Did you mean 'hks'" in str(err.value)
    with pytest.raises(UnknownDescriptorError) as err:
        get_descriptor_class("qqqqqq")
    assert "Did you mean" not in str(err.value) and "Registered:" in str(err.value)


def test_names_are_case_insensitive():
    assert get_descriptor_class("XYZ") is get_descriptor_class("xyz")


def test_module_class_target(plugin_module):
    cls = get_descriptor_class("sb_test_plugin:PlugDescriptor")
    assert cls.__name__ == "PlugDescriptor"
    d = make_descriptor("sb_test_plugin:PlugDescriptor", power=2.0)
    assert d.get_params() == {"power": 2.0}
    out = d.compute(icosphere(1))
    assert out.shape == (42, 1) and out.dtype == np.float32


def test_file_path_target(plugin_module):
    cls = get_descriptor_class(f"{plugin_module / 'sb_test_plugin.py'}:PlugDescriptor")
    assert cls.info.name == "plugdesc"


@pytest.mark.parametrize("target, match", [
    ("sb_test_plugin:NotADescriptor", "not a subclass"),
    ("sb_test_plugin:Missing", "has no attribute"),
    ("sb_no_such_module_q:Thing", "not found"),
    ("/no/such/file.py:Thing", "no such file"),
    (":Thing", "bad descriptor target"),
])
def test_bad_targets(plugin_module, target, match):
    with pytest.raises(DescriptorLoadError, match=match):
        get_descriptor_class(target)


def test_bad_parameters_list_valid_ones():
    with pytest.raises(TypeError, match="valid parameters"):
        make_descriptor("random", dimension=3)


def test_register_ad_hoc(plugin_module, clean_ad_hoc):
    register_descriptor("plug", "sb_test_plugin:PlugDescriptor")
    entry = {e.name: e for e in list_descriptors()}["plug"]
    assert entry.origin == "ad hoc" and entry.available
    assert make_descriptor("plug").info.name == "plugdesc"
    with pytest.raises(ValueError, match="already registered"):
        register_descriptor("plug", _Needy)
    register_descriptor("plug", _Needy, overwrite=True)
    assert get_descriptor_class("plug", check_requirements=False) is _Needy
    unregister_descriptor("plug")
    with pytest.raises(UnknownDescriptorError):
        get_descriptor_class("plug")
    with pytest.raises(TypeError):
        register_descriptor("bad", object)  # type: ignore[arg-type]


def test_entry_point_plugin_is_found(tmp_path, monkeypatch):
    """A distribution on sys.path declaring the entry point (what pip install writes)."""
    (tmp_path / "sb_test_plugin.py").write_text(PLUGIN_SOURCE)
    dist = tmp_path / "sb_fake_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: sb-fake-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[shapebench.descriptors]\nplugdesc = sb_test_plugin:PlugDescriptor\n"
        "hks = sb_test_plugin:PlugDescriptor\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        entries = {e.name: e for e in list_descriptors(load=True)}
        assert entries["plugdesc"].origin == "entry-point:sb-fake-plugin"
        assert entries["plugdesc"].available and entries["plugdesc"].info.name == "plugdesc"
        assert make_descriptor("plugdesc", power=3.0).get_params() == {"power": 3.0}
        # a plugin cannot take over a built-in name
        assert entries["hks"].origin == "builtin"
    finally:
        sys.modules.pop("sb_test_plugin", None)


# -- CLI (in process) ------------------------------------------------------------------
def test_cli_list(capsys):
    assert main(["descriptors", "list"]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines()[2:]}
    assert set(BUILTINS) <= set(lines)
    assert "builtin" in lines["xyz"] and lines["xyz"].rstrip().endswith("ok")
    assert main(["descriptors", "list", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    xyz = next(p for p in payload if p["name"] == "xyz")
    assert xyz["origin"] == "builtin" and xyz["available"] and xyz["learned"] is False


def test_cli_info(capsys):
    assert main(["descriptors", "info", "random"]) == 0
    out = capsys.readouterr().out
    assert "shapebench.descriptors.baselines:RandomDescriptor" in out
    assert "dim=16" in out and "learned     no" in out


def test_cli_unknown_name_exit_2(capsys):
    assert main(["descriptors", "info", "hsk"]) == 2
    assert "Did you mean 'hks'" in capsys.readouterr().err
    assert main(["descriptors", "check", "hsk"]) == 2


def test_cli_plugin_option_registers_ad_hoc(plugin_module, clean_ad_hoc, capsys):
    assert main(["descriptors", "list", "--plugin", "sb_test_plugin:PlugDescriptor"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("plugdesc"))
    assert "ad hoc" in line and line.rstrip().endswith("ok")
    assert main(["descriptors", "check", "plugdesc", "--quick",
                 "--plugin", "sb_test_plugin:PlugDescriptor"]) == 0
    out = capsys.readouterr().out
    assert "PASSED" in out and "rigid_motion       pass" in out


def test_cli_check_a_module_class_target(plugin_module, capsys):
    code = main(["descriptors", "check", "sb_test_plugin:PlugDescriptor", "--quick", "--json"])
    payload = json.loads(capsys.readouterr().out)
    assert code == 0 and payload["passed"]
    assert {r["name"]: r["status"] for r in payload["results"]}["nearest_neighbour"] == "skip"


def test_cli_check_fails_with_exit_1(plugin_module, capsys):
    target = f"{plugin_module / 'sb_test_plugin.py'}:IndexFeature"
    assert main(["descriptors", "check", target, "--quick"]) == 1
    out = capsys.readouterr().out
    assert "permutation        FAIL" in out and "FAILED (1 of 14)" in out


def test_cli_compute(tmp_path, capsys):
    from shapebench.geometry.io import write_mesh

    mesh = tmp_path / "sphere.off"
    write_mesh(mesh, icosphere(2))
    out = tmp_path / "out" / "random.npy"
    assert main(["descriptors", "compute", "random", str(mesh), "--out", str(out),
                 "--param", "dim=5", "--param", "seed=3"]) == 0
    X = np.load(out)
    assert X.shape == (162, 5) and X.dtype == np.float32
    expected = make_descriptor("random", dim=5, seed=3).compute(icosphere(2))
    np.testing.assert_array_equal(X, expected)
    assert main(["descriptors", "compute", "random", str(tmp_path / "nope.off"),
                 "--out", str(out)]) == 2


def test_parse_params():
    from shapebench.descriptors.cli import parse_params

    assert parse_params(["k=100", "recipe=sun2009", "times=[1, 2]", "x=false", "s='3'"]) == {
        "k": 100, "recipe": "sun2009", "times": [1, 2], "x": False, "s": "3"}
    with pytest.raises(ValueError, match="NAME=VALUE"):
        parse_params(["k"])
