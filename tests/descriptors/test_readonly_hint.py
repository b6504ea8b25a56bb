"""Shape arrays are read-only, and the docs and the conformance suite say so (probe 10)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapebench.descriptors.base import Descriptor, DescriptorInfo
from shapebench.kinds.testing import check_descriptor

TEMPLATES = Path(__file__).resolve().parents[2] / "bench" / "templates"  # shapebench new


class WritesItsInput(Descriptor):
    """What a C++ binding does: it writes into the buffer it is handed."""

    info = DescriptorInfo(name="writes_input", invariances=())

    def __init__(self, scale: float = 1.0):
        self.scale = scale

    def _compute(self, shape):
        native = np.asarray(shape.vertices)
        native *= self.scale  # raises: the array is read-only
        return native


def test_failing_check_prints_last_frame_and_the_read_only_hint():
    report = check_descriptor(WritesItsInput, quick=True)
    failed = [r for r in report.results if not r.passed]
    assert failed, report.format_table()
    message = next(r.message for r in failed if r.name == "output")
    assert "raised ValueError: output array is read-only" in message
    assert f"[at {__file__}:" in message and "in _compute: native *= self.scale" in message
    assert "Shape.vertices and Shape.faces are read-only: pass np.array(...)" in message
    assert "(-vv shows the whole traceback)" in message


def test_template_and_plugin_docs_say_arrays_are_read_only():
    for name in ("descriptor.py.tmpl", "descriptor_learned.py.tmpl", "README.md.tmpl"):
        text = (TEMPLATES / name).read_text()
        assert "READ-ONLY" in text or "read-only" in text, name
        assert "np.array(shape.vertices)" in text, name
