"""Optional datasets: entries a configuration lists whether or not their data is here.

A ``[[datasets]]`` entry with ``optional = true`` (``configs/field.toml`` lists the field's
benchmarks so) is *absent*, not an error, when its loader is not registered or its files
are not found under its root (:func:`shapebench.datasets.registry.locate_dataset`), and
so is an entry whose ``fit_on`` names an absent one. Absent entries are dropped before
planning, recorded in ``run.json`` (``absent_datasets``: label, name, reason) and printed
by ``shapebench run``. Data that is present but broken is still an error.
"""

from __future__ import annotations

import dataclasses
import logging

from shapebench.datasets.registry import dataset_names, locate_dataset
from shapebench.evaluation.config import BenchmarkConfig, ConfigError

logger = logging.getLogger(__name__)


def drop_absent(config: BenchmarkConfig) -> tuple[BenchmarkConfig, list[dict[str, str]]]:
    """``config`` without its absent optional datasets, and the list of those.

    Raises
    ------
    ConfigError
        When every dataset entry is absent (nothing to run).
    """
    absent: dict[str, dict[str, str]] = {}
    known = set(dataset_names())
    for spec in config.datasets:
        if not spec.optional:
            continue
        if spec.name not in known:
            reason = f"no loader registered for {spec.name!r}"
        else:
            listing = locate_dataset(spec.name, spec.root)
            reason = "" if listing.found else f"data not found ({listing.note})"
        if reason:
            absent[spec.label] = {"label": spec.label, "name": spec.name, "reason": reason}
    changed = True
    while changed:  # an entry fitted on an absent one is absent too
        changed = False
        for spec in config.datasets:
            if spec.label not in absent and spec.fit_on in absent:
                absent[spec.label] = {"label": spec.label, "name": spec.name,
                                      "reason": f"fit_on {spec.fit_on!r} is absent"}
                changed = True
    if not absent:
        return config, []
    kept = [spec for spec in config.datasets if spec.label not in absent]
    if not kept:
        raise ConfigError("every dataset of the configuration is absent: " + "; ".join(
            f"{a['label']}: {a['reason']}" for a in absent.values()))
    for item in absent.values():
        logger.warning("dataset %s (%s) is absent: %s", item["label"], item["name"], item["reason"])
    return dataclasses.replace(config, datasets=kept), list(absent.values())
