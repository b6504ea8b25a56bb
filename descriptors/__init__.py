"""Per-vertex shape descriptors: the common interface, the registry and the built-ins.

- :mod:`shapebench.descriptors.base`: :class:`Descriptor`, the scikit-learn-style contract
  every descriptor follows, and its metadata :class:`DescriptorInfo`.
- :mod:`shapebench.descriptors.registry`: find descriptors by name (built-ins, installed
  plugins, ``module:Class`` targets): :func:`make_descriptor`, :func:`list_descriptors`.
- Built-ins (imported only when asked for, :data:`~shapebench.descriptors.registry.BUILTINS`):
  ``spectral`` (HKS, WKS, GPS), ``baselines`` (xyz, random), ``osd``, ``triplet_cnn`` and
  ``diffusionnet`` (both need torch).
- :mod:`shapebench.descriptors.cli`: ``shapebench descriptors list|info|check|new|compute``
  (``list``, ``check`` and ``new`` are aliases of ``shapebench list|check|new descriptor``).

The conformance suite a descriptor must pass lives in :mod:`shapebench.kinds.testing`.
Importing this package imports no descriptor module and no torch.
"""

from shapebench.descriptors.base import Descriptor, DescriptorInfo, NotFittedError
from shapebench.descriptors.registry import (
    MissingRequirementError,
    UnknownDescriptorError,
    get_descriptor_class,
    list_descriptors,
    make_descriptor,
    register_descriptor,
)

__all__ = [
    "Descriptor",
    "DescriptorInfo",
    "MissingRequirementError",
    "NotFittedError",
    "UnknownDescriptorError",
    "get_descriptor_class",
    "list_descriptors",
    "make_descriptor",
    "register_descriptor",
]
