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

def example_config(kind: str, name: str) -> str:
    """The ``example.toml`` of a new ``kind``: the plugin beside built-ins on the tiny
    synthetic dataset (seconds), so that the report ranks them."""
    sections = get_kind(kind).example_sections(name)
    lines = [f"# `shapebench run --config example.toml`: {name} beside built-ins",
             f'name = "{name}"', "max_queries = 200"]
    metrics = sections.pop("metrics")
    if metrics != ["geodesic_error"]:  # the default metric list needs no line
        lines.append("metrics = [" + ", ".join(f'"{m}"' for m in metrics) + "]")
    for section, names in sections.items():
        for entry in names:
            lines += ["", f"[[{section}]]", f'name = "{entry}"']
            if section == "datasets":
                if entry == "synthetic":
                    lines.append('options = { preset = "tiny" }')
                lines.append("n_pairs = 2")
    return "\n".join(lines) + "\n"


def class_name_for(name: str, kind: str = "descriptor") -> str:
    """``("my_desc", "descriptor")`` -> ``"MyDescDescriptor"``; a dataset gets ``load_<name>``
    (:meth:`~shapebench.kinds.table.Kind.attr_name`)."""
    return get_kind(kind).attr_name(name)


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
    if learned and spec.learned_template is None:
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
              "summary": spec.learned_summary if learned else spec.summary,
              "check_options": ", quick=True" if "quick" in spec.suite_options else ""}
    values["notes"] = Template(spec.notes).substitute(values)
    files = {
        "pyproject.toml": _template("pyproject.toml.tmpl"),
        "README.md": _template("README.md.tmpl"),
        "example.toml": Template(example_config(kind, name)),
        f"{package}/__init__.py": _template("__init__.py.tmpl"),
        f"{package}/{kind}.py": _template(spec.learned_template if learned
                                          else spec.template),
        "tests/test_conformance.py": _template("test_conformance.py.tmpl"),
    }
    for relative, template in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(template.substitute(values))
    logger.info("wrote %s plugin %s (%s) to %s", kind, name, attr, root)
    return root
