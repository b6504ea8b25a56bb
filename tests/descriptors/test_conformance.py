"""The conformance suite (shapebench.kinds.testing): every registered descriptor passes it, and
deliberately broken descriptors fail exactly the checks they break."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from shapebench.descriptors.base import Descriptor, DescriptorInfo, NotFittedError
from shapebench.descriptors.registry import available_descriptors, get_descriptor_class
from shapebench.geometry.shape import Shape
from shapebench.kinds.testing import (
    CHECKS,
    ConformanceReport,
    assert_conforms,
    bumpy_ellipsoid,
    check_descriptor,
    relative_difference,
)

# Registered descriptors that are known to fail a check, with the reason. Strict: if
# the check starts passing, the test says so and the entry must go.
KNOWN_FAILURES: dict[str, dict[str, str]] = {}


def _failed(report: ConformanceReport) -> set[str]:
    return {r.name for r in report.failures}


# Registered descriptors whose suite run takes more than ~20 s even with their
# conformance_params() (feature extraction dominates).
SLOW = {"triplet_cnn"}


# -- every registered descriptor -------------------------------------------------------
@pytest.mark.parametrize("name", [
    pytest.param(name, marks=pytest.mark.slow) if name in SLOW else name
    for name in available_descriptors()])
def test_registered_descriptor_conforms(name):
    cls = get_descriptor_class(name)
    if cls.info.learned and "conformance_params" not in vars(cls):
        pytest.fail(f"{name} is learned but defines no conformance_params(): the suite would "
                    "train it with its default (full) budget; return small settings there")
    report = check_descriptor(name, quick=True)
    assert [r.name for r in report.results] == list(CHECKS)
    expected = set(KNOWN_FAILURES.get(name, {}))
    assert _failed(report) == expected, report.format_table()


# -- reference descriptors (defined here) ----------------------------------------------
def _radial(shape: Shape) -> np.ndarray:
    """Distance of each vertex to the vertex centroid: rigid invariant, per vertex."""
    v = shape.vertices - shape.vertices.mean(axis=0)
    return np.linalg.norm(v, axis=1)


class Radial(Descriptor):
    """Correct: claims rigid invariance, which it has."""

    info = DescriptorInfo(name="radial", kind="baseline", invariances=("rigid",))

    def __init__(self, power: float = 1.0) -> None:
        self.power = power

    def _compute(self, shape):
        r = _radial(shape)
        return np.stack([r ** self.power, r ** (2 * self.power)], axis=1)


class WrongDtype(Radial):
    info = DescriptorInfo(name="wrong_dtype", invariances=("rigid",))

    def compute(self, shape):  # bypasses the base class's float32 cast
        return self._compute(shape).astype(np.float64)


class NonFinite(Radial):
    info = DescriptorInfo(name="non_finite", invariances=("rigid",))

    def _compute(self, shape):
        out = super()._compute(shape)
        out[np.argmax(out[:, 0]), 0] = np.nan  # at a vertex, not an index: still equivariant
        return out


class IndexDependent(Radial):
    """Uses the vertex index: rigid invariant, but rows do not follow a permutation."""

    info = DescriptorInfo(name="index_dependent", invariances=("rigid",))

    def _compute(self, shape):
        return np.stack([_radial(shape), np.arange(shape.n_vertices) / shape.n_vertices], 1)


class Nondeterministic(Radial):
    info = DescriptorInfo(name="nondeterministic", invariances=("rigid",))

    def _compute(self, shape):
        noise = np.random.default_rng().standard_normal(shape.n_vertices)
        return np.stack([_radial(shape), noise], axis=1)


class FakeIsometric(Descriptor):
    """Claims isometry invariance but is noise seeded by the shape: must fail the NN check."""

    info = DescriptorInfo(name="fake_isometric", invariances=("isometry",))

    def __init__(self, dim: int = 8) -> None:
        self.dim = dim

    def _compute(self, shape):
        rng = np.random.default_rng(int(shape.hash[:12], 16))
        return rng.standard_normal((shape.n_vertices, self.dim))


class ChangesParams(Radial):
    info = DescriptorInfo(name="changes_params", invariances=("rigid",))

    def __init__(self, power: float = 1.0) -> None:
        self.power = float(power) * 2.0  # __init__ must store parameters unchanged


class LearnsInInit(Radial):
    info = DescriptorInfo(name="learns_in_init", invariances=("rigid",))

    def __init__(self, power: float = 1.0) -> None:
        self.power = power
        self.table_ = {}  # learned state belongs to fit()


class LearnedRadial(Descriptor):
    """Correct learned descriptor: radial distance divided by a scale fitted on the data."""

    info = DescriptorInfo(name="learned_radial", learned=True, kind="learned",
                          invariances=("rigid",))

    def __init__(self, power: float = 1.0) -> None:
        self.power = power

    def fit(self, shapes, correspondences=None, **fit_params):
        self.scale_ = float(np.mean([_radial(s).mean() for s in shapes]))
        return self

    def _compute(self, shape):
        return (_radial(shape) / self.scale_)[:, None] ** self.power

    def weights_hash(self):
        if not hasattr(self, "scale_"):
            return None
        return hashlib.sha1(np.float64(self.scale_).tobytes()).hexdigest()

    def save(self, path):
        Path(path).write_text(json.dumps({"params": self.get_params(), "scale": self.scale_}))
        return Path(path)

    def load(self, path):
        state = json.loads(Path(path).read_text())
        self.set_params(**state["params"])
        self.scale_ = state["scale"]
        return self


class ForgetsOnLoad(LearnedRadial):
    info = DescriptorInfo(name="forgets_on_load", learned=True, invariances=("rigid",))

    def load(self, path):
        super().load(path)
        self.scale_ = 1.0
        return self


class NoNotFittedError(LearnedRadial):
    info = DescriptorInfo(name="no_not_fitted", learned=True, invariances=("rigid",))

    def compute(self, shape):  # skips the base class's is_fitted guard
        if not hasattr(self, "scale_"):
            return np.zeros((shape.n_vertices, 1), dtype=np.float32)
        return super().compute(shape)


class NoWeightsHash(LearnedRadial):
    info = DescriptorInfo(name="no_weights_hash", learned=True, invariances=("rigid",))

    def weights_hash(self):
        return None


class LearnedWithoutSave(Descriptor):
    info = DescriptorInfo(name="learned_without_save", learned=True, invariances=("rigid",))

    def __init__(self) -> None:
        pass

    def fit(self, shapes, correspondences=None, **fit_params):
        self.scale_ = 1.0
        return self

    def _compute(self, shape):
        return _radial(shape)[:, None]


def test_correct_descriptors_pass_everything():
    report = assert_conforms(Radial, quick=True)
    assert report["nearest_neighbour"].skipped and report["scale"].skipped
    assert not report["rigid_motion"].skipped and not report["permutation"].skipped
    learned = assert_conforms(LearnedRadial, quick=True)
    assert not learned["save_load"].skipped and not learned["not_fitted"].skipped


@pytest.mark.parametrize("cls, expected", [
    (WrongDtype, {"output"}),
    (NonFinite, {"output"}),
    (IndexDependent, {"permutation"}),
    (ChangesParams, {"get_params"}),
    (LearnsInInit, {"constructor"}),
    (ForgetsOnLoad, {"save_load"}),
    (NoNotFittedError, {"not_fitted"}),
    (NoWeightsHash, {"save_load", "cache"}),
    (LearnedWithoutSave, {"metadata", "save_load", "cache"}),
])
def test_broken_descriptor_fails_exactly_its_checks(cls, expected):
    report = check_descriptor(cls, quick=True)
    assert _failed(report) == expected, report.format_table()


def test_nondeterministic_descriptor_fails():
    report = check_descriptor(Nondeterministic, quick=True)
    assert {"deterministic", "pickle", "cache", "permutation", "rigid_motion"} <= _failed(report)
    assert "second compute() differs" in report["deterministic"].message


def test_noise_claiming_isometry_fails_the_nearest_neighbour_check():
    report = check_descriptor(FakeIsometric, quick=True)
    assert not report["nearest_neighbour"].passed
    assert "chance" in report["nearest_neighbour"].message
    assert not report.passed
    with pytest.raises(AssertionError, match="nearest_neighbour"):
        assert_conforms(FakeIsometric, quick=True)


def test_instance_name_and_target_are_accepted():
    by_instance = check_descriptor(Radial(power=2.0), quick=True, checks=["output"])
    assert by_instance.params == {"power": 2.0} and by_instance.passed
    by_name = check_descriptor("xyz", quick=True, checks=["output", "rigid_motion"])
    assert by_name.passed and by_name["rigid_motion"].skipped
    by_target = check_descriptor("shapebench.descriptors.baselines:XYZ", quick=True,
                                 checks=["metadata"])
    assert by_target.passed
    with pytest.raises(ValueError, match="unknown checks"):
        check_descriptor(Radial, checks=["nope"])


def test_a_fitted_instance_is_not_refitted():
    d = LearnedRadial().fit([bumpy_ellipsoid(1)])
    scale = d.scale_
    report = check_descriptor(d, quick=True)
    assert report.passed, report.format_table()
    assert d.scale_ == scale and "fresh instance" in report["fit"].message


def test_crash_in_compute_is_a_failure_not_an_exception():
    class Crashes(Radial):
        info = DescriptorInfo(name="crashes", invariances=("rigid",))

        def _compute(self, shape):
            raise RuntimeError("boom")

    report = check_descriptor(Crashes, quick=True)
    assert "raised RuntimeError: boom" in report["output"].message
    assert not report.passed
    assert "FAIL" in report.format_table()


def test_unfitted_learned_descriptor_raises_not_fitted():
    with pytest.raises(NotFittedError):
        LearnedRadial().compute(bumpy_ellipsoid(1))


# -- the helpers -----------------------------------------------------------------------
def test_relative_difference():
    a = np.array([[1.0, 1000.0], [2.0, 2000.0]])
    assert relative_difference(a, a) == 0.0
    b = a.copy()
    b[0, 0] += 0.02  # 1 % of column 0, 0.001 % of the whole array
    assert relative_difference(a, b) == pytest.approx(0.01)
    assert relative_difference(a, a[:1]) == float("inf")
    c = a.copy()
    c[1, 1] = np.nan
    assert relative_difference(c, c) == 0.0
    assert relative_difference(a, c) == float("inf")


def test_bumpy_ellipsoid_has_no_mirror_symmetry():
    shape = bumpy_ellipsoid(3)
    assert shape.n_vertices == 642
    v = shape.vertices - shape.vertices.mean(axis=0)
    for axis in range(3):
        mirrored = v.copy()
        mirrored[:, axis] *= -1
        nearest = np.min(np.linalg.norm(v[:, None] - mirrored[None], axis=2), axis=1)
        assert nearest.max() > 0.05
