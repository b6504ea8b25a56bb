"""``shapebench new KIND NAME``: write a plugin package of any component kind.

The package works after ``pip install -e DIR/NAME``::

    DIR/NAME/
        pyproject.toml              # [project.entry-points."shapebench.<kinds>"]
        README.md
        example.toml                # `shapebench run --config example.toml`: NAME beside built-ins
        NAME_pkg/__init__.py
        NAME_pkg/<kind>.py          # the component (a descriptor may be --learned)
        tests/test_conformance.py   # the kind's conformance suite on the class

So a new component goes from nothing to a ranked report in three commands::

    shapebench new matcher my_matcher
    pip install -e my_matcher
    shapebench run --config my_matcher/example.toml --out runs/my_matcher

The files come from ``shapebench/templates/*.tmpl`` with ``$name``-style placeholders
(:class:`string.Template`).
"""

from __future__ import annotations

import keyword
import logging
import re
import shutil
from importlib import resources
from pathlib import Path
from string import Template

from shapebench.kinds.table import get_kind

logger = logging.getLogger(__name__)

NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]*")

#: What each kind's template does (one line, for pyproject and README).
SUMMARIES = {
    "descriptor": "scale-normalised heat kernel signature (shapebench plugin template)",
    "descriptor-learned": "learned linear map of heat kernel features (shapebench plugin template)",
    "matcher": "standardised nearest neighbours in descriptor space (shapebench plugin template)",
    "metric": "exact and near hits of a correspondence (shapebench plugin template)",
    "method": "principal-axes alignment and nearest neighbours (shapebench plugin template)",
    "dataset": "jittered synthetic shapes with exact ground truth (shapebench plugin template)",
}

#: Where to start editing, per kind (README).
NOTES = {
    "descriptor": "Edit `$package/descriptor.py`: keep `__init__` to storing its keyword "
                  "parameters, put the computation in `_compute(shape) -> (n_vertices, d)` and "
                  "describe the descriptor in `info` (name, version, learned, invariances, "
                  "requires, citation).",
    "matcher": "Edit `$package/matcher.py`: `match(source, target, queries=None, seed=0)` "
               "returns a `Correspondence` from source to target vertices; `info.needs` says "
               "what the benchmark hands it (descriptors, spectra, geodesics).",
    "metric": "Edit `$package/metric.py`: `update(pair, correspondence)` accumulates one pair "
              "and returns its rows; `compute()` returns the cell's `scores` (and `curves`); "
              "`info.columns` are the columns of the report's ranked tables.",
    "method": "Edit `$package/method.py`: `fit(shapes, template_to_vertex)` returns self, "
              "`match(source, target, queries)` the target vertex of every query.",
    "dataset": "Edit `$package/dataset.py`: the loader returns a `Dataset` of `MeshRecord`s "
               "(shape and `template_to_vertex` ground truth), splits and test pairs.",
}

def example_config(kind: str, name: str) -> str:
    """The ``example.toml`` of a new ``kind``: the plugin beside built-ins on the tiny
    synthetic dataset (seconds), so that the report ranks them."""
    datasets = [name] if kind == "dataset" else ["synthetic"]
    sections = {"datasets": datasets,
                "descriptors": {"descriptor": [name, "hks"], "dataset": ["wks", "xyz"]}.get(
                    kind, ["wks"]),
                "matchers": ["nn", name] if kind == "matcher" else ["nn"],
                "methods": [name] if kind == "method" else []}
    lines = [f"# `shapebench run --config example.toml`: {name} beside built-ins",
             f'name = "{name}"', "max_queries = 200"]
    if kind == "metric":
        lines.append(f'metrics = ["geodesic_error", "{name}"]')
    for section, names in sections.items():
        for entry in names:
            lines += ["", f"[[{section}]]", f'name = "{entry}"']
            if section == "datasets":
                if entry == "synthetic":
                    lines.append('options = { preset = "tiny" }')
                lines.append("n_pairs = 2")
    return "\n".join(lines) + "\n"


def class_name_for(name: str, kind: str = "descriptor") -> str:
    """``("my_desc", "descriptor")`` -> ``"MyDescDescriptor"``; a dataset gets ``load_<name>``."""
    if kind == "dataset":
        return f"load_{name}"
    suffix = kind.capitalize()
    camel = "".join(part[:1].upper() + part[1:] for part in name.split("_") if part)
    return camel if camel.endswith(suffix) else f"{camel}{suffix}"


def _template(filename: str) -> Template:
    return Template((resources.files("shapebench") / "templates" / filename).read_text())


def scaffold_component(kind: str, name: str, directory: str | Path = ".", *,
                       learned: bool = False, force: bool = False) -> Path:
    """Write a plugin package for a ``kind`` called ``name``; return its folder.

    Parameters
    ----------
    kind : str
        ``descriptor``, ``matcher``, ``metric``, ``method`` or ``dataset``.
    name : str
        Registry name: lower case letters, digits and underscores, starting with a
        letter; not a registered name of that kind. The package is ``{name}_pkg``, the
        distribution ``shapebench-{name}`` (underscores as dashes).
    directory : str or Path
        Parent folder; the package goes to ``directory/name``.
    learned : bool
        Descriptors only: the learned template (``fit``/``save``/``load``).
    force : bool
        Replace an existing ``directory/name``.

    Raises
    ------
    ValueError
        Bad kind or name, a name already registered, ``learned`` for another kind, or
        the folder exists (without ``force``).
    """
    spec = get_kind(kind)
    kind = spec.name
    if not NAME_PATTERN.fullmatch(name) or keyword.iskeyword(name):
        raise ValueError(f"bad {kind} name {name!r}: use lower case letters, digits and "
                         "underscores, starting with a letter")
    if learned and kind != "descriptor":
        raise ValueError("--learned is for descriptors only")
    if name in spec.registry.names():
        raise ValueError(f"{name!r} is already a registered {kind} name: a plugin of that "
                         "name would be shadowed; choose another")
    root = Path(directory).expanduser() / name
    if root.exists():
        if not force:
            raise ValueError(f"{root} already exists (pass force=True / --force to replace it)")
        shutil.rmtree(root)
    package = f"{name}_pkg"
    attr = class_name_for(name, kind)
    values = {"name": name, "kind": kind, "package": package, "module": kind, "attr": attr,
              "class_name": attr, "group": spec.registry.group,
              "dist": f"shapebench-{name.replace('_', '-')}",
              "summary": SUMMARIES["descriptor-learned" if learned else kind],
              "check_options": ", quick=True" if kind == "descriptor" else ""}
    values["notes"] = Template(NOTES[kind]).substitute(values)
    files = {
        "pyproject.toml": _template("pyproject.toml.tmpl"),
        "README.md": _template("README.md.tmpl"),
        "example.toml": Template(example_config(kind, name)),
        f"{package}/__init__.py": _template("__init__.py.tmpl"),
        f"{package}/{kind}.py": _template("descriptor_learned.py.tmpl" if learned
                                          else f"{kind}.py.tmpl"),
        "tests/test_conformance.py": _template("test_conformance.py.tmpl"),
    }
    for relative, template in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(template.substitute(values))
    logger.info("wrote %s plugin %s (%s) to %s", kind, name, attr, root)
    return root
