"""The learned descriptor of Chen, Wang & Qin 2018: multi-scale features + a triplet CNN.

Modules: the features of section 4.1 by layer, :mod:`.recipe` (what defines them),
:mod:`.signatures` (per vertex), :mod:`.regions` (the balls) and :mod:`.features` (region
statistics, images, normalisation, the features of a shape); :mod:`.network` (4.2,
torch), :mod:`.triplets` (4.4 / 5.1), :mod:`.training` (4.3, torch: the CNN's steps in
the loop of :mod:`shapebench.descriptors.learning`) and :mod:`.descriptor` (the
registered ``triplet_cnn`` descriptor). Importing this package imports no torch:
:class:`TripletCNNDescriptor` is loaded on first access.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TripletCNNDescriptor", "RECIPES"]


def __getattr__(name: str) -> Any:
    if name == "TripletCNNDescriptor":
        from shapebench.descriptors.triplet_cnn.descriptor import TripletCNNDescriptor

        return TripletCNNDescriptor
    if name == "RECIPES":
        from shapebench.descriptors.triplet_cnn.features import RECIPES

        return RECIPES
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
