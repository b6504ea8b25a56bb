"""Moved to :mod:`shapebench.descriptors.learning.state` (the learning core); this name
stays importable for existing scripts."""

from shapebench.descriptors.learning.state import (  # noqa: F401
    TrainingCheckpoint,
    expected_steps,
    training_data_hash,
)
