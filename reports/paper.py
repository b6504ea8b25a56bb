"""The seed paper's published figures (Chen, Wang & Qin 2018) beside the paper's own method.

Its numbers are rows of the published-results table (:mod:`shapebench.reports.published`,
``references/published.toml``) under the ``chen2018`` protocol; its protocol notes and
test-set sizes are in ``references/chen2018.toml``.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from typing import Any

import numpy as np
import pandas as pd

from shapebench.reports.tables import match_columns

REFERENCE = "chen2018.toml"  # the paper's published numbers (reports/references/)


def load_reference(name: str = REFERENCE) -> dict[str, Any]:
    """The seed paper's protocol notes and test sets (``references/<name>``), and its
    published figures (``figures``): the published table's rows under the ``chen2018``
    protocol, each with ``dataset``, ``label``, ``method`` (registry name), optional
    ``matcher``, ``column`` (the summary table's column label) and ``value`` (%)."""
    import tomllib

    from shapebench.evaluation.metrics import report_columns
    from shapebench.reports.published import load_published

    text = resources.files("shapebench.reports").joinpath("references", name).read_text(encoding="utf-8")
    reference = tomllib.loads(text)
    labels = {c.metric: c.label for kind in ("descriptor", "match") for c in report_columns(kind)}
    table = load_published()
    figures = []
    for _, row in table[(table["protocol"] == "chen2018") & (table["ours"] != "")].iterrows():
        fig = {"dataset": row["benchmark"], "label": row["label"] or row["method"],
               "method": row["ours"], "column": labels.get(row["metric"], row["metric"]),
               "value": float(row["value"]), "source": row["source"], "grade": row["grade"]}
        if row["ours_matcher"]:
            fig["matcher"] = row["ours_matcher"]
        figures.append(fig)
    reference["figures"] = figures
    return reference


#: The paper's benchmarks (Chen et al. 2018: FAUST, SCAPE, TOSCA) by loader name, with the
#: remeshed releases of the same shapes. The anisotropic remeshings (``faust_a``,
#: ``scape_a``) and the field's other benchmarks are not the paper's: no block there.
PAPER_DATASETS = {"faust": "FAUST", "faust_r": "FAUST", "scape": "SCAPE", "scape_r": "SCAPE",
                  "tosca": "TOSCA", "tosca_r": "TOSCA", "tosca_r_noniso": "TOSCA"}


def paper_key(dataset: str, name: str | None = None) -> str | None:
    """``"FAUST"``, ``"SCAPE"`` or ``"TOSCA"`` for one of the paper's datasets, else None.

    ``name`` is the dataset's loader name (:data:`PAPER_DATASETS`); without it the label is
    read: a loader name itself, or a label naming FAUST, SCAPE or TOSCA that is not an
    anisotropic remeshing (``..._a``, ``aniso``).
    """
    if name:
        return PAPER_DATASETS.get(name.lower())
    label = dataset.lower()
    if label in PAPER_DATASETS:
        return PAPER_DATASETS[label]
    if label.endswith("_a") or "aniso" in label:
        return None
    for key in ("faust", "scape", "tosca"):
        if key in label:
            return key.upper()
    return None


def paper_comparison(dataset: str, descriptor_table: pd.DataFrame, match_table: pd.DataFrame,
                     descriptor_names: Mapping[str, str] | None = None,
                     matcher_names: Mapping[str, str] | None = None,
                     reference: Mapping[str, Any] | None = None,
                     dataset_name: str | None = None) -> pd.DataFrame | None:
    """The paper's published figures, each beside the rows of the paper's own method.

    A figure (see ``references/chen2018.toml``) names a ``method`` (registry name:
    ``triplet_cnn``, ``hks``, ``rf``) and optionally a ``matcher``; it is set beside every
    series here whose descriptor (or method) has that registry name and whose matcher
    matches, one row each (e.g. both triplet_cnn recipes), and nowhere else.
    ``descriptor_names``/``matcher_names`` map labels to registry names (default: the
    label itself). Returns ``None`` when the dataset is not one the paper used; columns:
    ``figure``, ``paper (%)``, ``here (%)``, ``series here``.
    """
    from shapebench.reports.figures import _base, matcher_of

    key = paper_key(dataset, dataset_name)
    reference = reference if reference is not None else load_reference()
    if key is None or key not in reference.get("datasets", {}):
        return None
    names = dict(descriptor_names or {})
    matchers = dict(matcher_names or {})

    def registry(label: str, mapping: Mapping[str, str]) -> str:
        return str(mapping.get(label, label))

    rows = []
    for fig in (f for f in reference.get("figures", []) if f["dataset"] == key):
        column = fig["column"]
        table = match_table if column in {c[1] for c in match_columns()} else descriptor_table
        picks = []
        for series in table.index:
            matcher = matcher_of(series)
            if matcher:  # "descriptor + matcher"
                ok = registry(_base(series), names) == fig["method"] and (
                    "matcher" not in fig or registry(_base(matcher), matchers) == fig["matcher"])
            else:  # a descriptor alone, or a method (rf, cn) in the correspondence table
                own = matchers if table is match_table else names
                ok = registry(_base(series), own) == fig["method"] and "matcher" not in fig
            if ok and column in table and not pd.isna(table.loc[series, column]):
                picks.append(series)
        for series in picks:
            rows.append({"figure": fig["label"], "paper (%)": float(fig["value"]),
                         "here (%)": 100 * float(table.loc[series, column]), "series here": series})
        if not picks:
            what = fig["method"] + (f" + {fig['matcher']}" if "matcher" in fig else "")
            rows.append({"figure": fig["label"], "paper (%)": float(fig["value"]), "here (%)": np.nan,
                         "series here": f"no {what} series in this run"})
    return pd.DataFrame(rows)


def paper_warnings(dataset: str, n_pairs: int, reference: Mapping[str, Any] | None = None) -> list[str]:
    """Why the run's numbers are not the paper's: fewer pairs, other protocol and data."""
    reference = reference if reference is not None else load_reference()
    info = reference.get("datasets", {}).get(paper_key(dataset) or "", {})
    out = []
    if info and n_pairs < int(info.get("pairs", 0)):
        out.append(f"Warning: this run evaluated {n_pairs} pair(s) of {dataset}; the paper's test set "
                   f"has {info['test_shapes']} shapes, i.e. {info['pairs']} pairs (the paper does "
                   "not list its pairs). Differences smaller than the confidence intervals in the "
                   "tables above say nothing.")
    return out + list(reference.get("protocol_notes", [])) + list(info.get("notes", []))
