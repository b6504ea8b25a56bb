"""Correspondence as per-vertex classification: the RF and CN baselines of the paper's Fig. 8.

Both baselines learn to label every vertex of a shape with a *template point* (a class),
from per-vertex features, on the training split; a pair ``(A, B)`` is then matched by
labelling both shapes:

    P_A = p(class | vertex of A)  (n_queries, C),   P_B = p(class | vertex of B)  (n_B, C)
    match(i) = argmax_j  P_A[i] . P_B[j]    (the probability that i and j share a label)

- :class:`RandomForestMatcher` (``rf``): Rodola, Rota Bulo, Windheuser, Vestner,
  Cremers, "Dense non-rigid shape correspondence using random forests", CVPR 2014. A
  scikit-learn random forest on WKS features. Differences from the original: the classes
  are ``n_classes`` farthest-point-sampled template points rather than every template
  vertex (to keep training tractable on a laptop), and the paper's consistency
  regularisation of the predicted map is not applied (the map is the plain
  label-agreement argmax above).
- :class:`ClassifierNetworkMatcher` (``cn``): in the spirit of Wei, Huang, Fang, Yang,
  "Dense human body correspondences using convolutional networks", CVPR 2016. Wei et al.
  classify pixels of *depth images* rendered from many viewpoints with a deep CNN and
  aggregate the predictions on the surface; here a multilayer perceptron (torch)
  classifies *per-vertex spectral descriptors* (WKS by default) into the same template
  classes. It is therefore a per-vertex network classifier with Wei et al.'s training
  target, not a reimplementation of their image pipeline.

Training labels: for each training shape, vertex ``template_to_vertex[t_c]`` gets class
``c`` where ``t_c`` is the template index of class ``c``; with ``ring > 0`` the vertices
within that many edges get the same label too (more samples per class).
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from shapebench.geometry.sampling import farthest_points
from shapebench.geometry.shape import Shape
from shapebench.matching.base import Method, MethodInfo

logger = logging.getLogger(__name__)


def _features(shape: Shape, feature: str, feature_params: dict[str, Any]) -> np.ndarray:
    from shapebench.descriptors.registry import make_descriptor

    return make_descriptor(feature, **feature_params).compute_cached(shape)


def _ring_neighbours(shape: Shape, vertices: np.ndarray, ring: int) -> list[np.ndarray]:
    """For each vertex, the vertices within ``ring`` edges (including itself)."""
    if ring <= 0:
        return [np.array([v]) for v in vertices]
    e = shape.edges()
    n = shape.n_vertices
    adj = sp.coo_matrix((np.ones(len(e) * 2), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                        shape=(n, n)).tocsr() + sp.identity(n, format="csr")
    reach = adj
    for _ in range(ring - 1):
        reach = reach @ adj
    reach = reach.tocsr()
    return [reach.indices[reach.indptr[v]:reach.indptr[v + 1]] for v in vertices]


def choose_template_classes(template_to_vertex: np.ndarray, shape: Shape, n_classes: int,
                            seed: int) -> np.ndarray:
    """Template indices of ``n_classes`` classes, farthest-point spread on ``shape``.

    Parameters
    ----------
    template_to_vertex : (n_template,) int64
        Ground truth of the reference training shape.
    shape : Shape
        That shape (for Euclidean farthest-point sampling of its template vertices).

    Returns
    -------
    (C,) int64 template indices.
    """
    present = np.flatnonzero(template_to_vertex >= 0)
    if n_classes >= present.size:
        return present
    first = int(np.random.default_rng(seed).integers(present.size))
    picked = farthest_points(shape.vertices[template_to_vertex[present]], n_classes, first=first)
    return present[np.sort(picked)]


class TemplateClassifierMatcher(Method):
    """Shared logic: build the labelled training set, fit, label vertices, match pairs.

    Subclasses implement :meth:`_fit_classifier` and :meth:`_predict_proba`. A
    :class:`~shapebench.evaluation.methods.Method` (scikit-learn's estimator contract): ``get_params``
    returns every constructor parameter.
    """

    info = MethodInfo("template-classifier")

    def __init__(self, feature: str = "wks", feature_params: dict | None = None,
                 n_classes: int = 500, ring: int = 1, seed: int = 0) -> None:
        self.feature = feature
        self.feature_params = feature_params
        self.n_classes = n_classes
        self.ring = ring
        self.seed = seed

    def features(self, shape: Shape) -> np.ndarray:
        """Per-vertex input features, ``(n_vertices, d) float32``."""
        return _features(shape, self.feature, dict(self.feature_params or {}))

    def training_set(self, shapes: Sequence[Shape], correspondences: Sequence[np.ndarray]
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Features ``(n_samples, d) float32`` and class labels ``(n_samples,) int64``."""
        if len(shapes) != len(correspondences) or not shapes:
            raise ValueError("need one correspondence array per training shape (and >= 1 shape)")
        self.classes_ = choose_template_classes(np.asarray(correspondences[0]), shapes[0],
                                                self.n_classes, self.seed)
        xs, ys = [], []
        for shape, t2v in zip(shapes, correspondences, strict=True):
            t2v = np.asarray(t2v)
            feats = self.features(shape)
            verts = t2v[self.classes_]
            ok = verts >= 0
            rings = _ring_neighbours(shape, verts[ok], self.ring)
            labels = np.flatnonzero(ok)
            for label, ring_vertices in zip(labels, rings, strict=True):
                xs.append(feats[ring_vertices])
                ys.append(np.full(ring_vertices.size, label, dtype=np.int64))
        return np.concatenate(xs).astype(np.float32), np.concatenate(ys)

    def fit(self, shapes: Sequence[Shape], correspondences: Sequence[np.ndarray]
            ) -> TemplateClassifierMatcher:
        X, y = self.training_set(shapes, correspondences)
        logger.info("%s: %d training samples, %d classes", self.info.name, len(y), len(self.classes_))
        self._fit_classifier(X, y)
        return self

    def predict_proba(self, shape: Shape, vertices: np.ndarray | None = None) -> np.ndarray:
        """Class probabilities ``(n, C) float32`` of the given vertices (all by default)."""
        feats = self.features(shape)
        if vertices is not None:
            feats = feats[np.asarray(vertices)]
        return np.asarray(self._predict_proba(feats), dtype=np.float32)

    def match(self, source: Shape, target: Shape, queries: np.ndarray,
              chunk: int = 1024) -> np.ndarray:
        """Target vertex for each query vertex of ``source``, ``(n_queries,) int64``."""
        pa = self.predict_proba(source, queries)
        pb = self.predict_proba(target)
        out = np.empty(len(queries), dtype=np.int64)
        for start in range(0, len(queries), chunk):
            out[start:start + chunk] = np.argmax(pa[start:start + chunk] @ pb.T, axis=1)
        return out

    def weights_hash(self) -> str:
        raise NotImplementedError

    # subclass hooks
    def _fit_classifier(self, X: np.ndarray, y: np.ndarray) -> None:
        raise NotImplementedError

    def _predict_proba(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class RandomForestMatcher(TemplateClassifierMatcher):
    """``rf``: random-forest classification of vertices into template points (Rodola 2014).

    Parameters
    ----------
    n_estimators, max_depth, min_samples_leaf : forest parameters (scikit-learn).
    n_jobs : int
        Threads for the forest; keep it at 1 inside parallel benchmark workers.
    """

    info = MethodInfo(name="rf", summary="random-forest vertex classification into template points",
                      reference="Rodola et al., Dense non-rigid shape correspondence using random forests, "
                      "CVPR 2014")

    def __init__(self, feature: str = "wks", feature_params: dict | None = None,
                 n_classes: int = 500, ring: int = 1, seed: int = 0, n_estimators: int = 40,
                 max_depth: int | None = 25, min_samples_leaf: int = 1, n_jobs: int = 1) -> None:
        super().__init__(feature, feature_params, n_classes, ring, seed)
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.n_jobs = n_jobs

    def _fit_classifier(self, X: np.ndarray, y: np.ndarray) -> None:
        from sklearn.ensemble import RandomForestClassifier

        self.forest_ = RandomForestClassifier(
            n_estimators=self.n_estimators, max_depth=self.max_depth,
            min_samples_leaf=self.min_samples_leaf, max_features="sqrt",
            random_state=self.seed, n_jobs=self.n_jobs)
        self.forest_.fit(X, y)
        self.labels_ = self.forest_.classes_

    def _predict_proba(self, X: np.ndarray) -> np.ndarray:
        proba = self.forest_.predict_proba(X)
        full = np.zeros((X.shape[0], len(self.classes_)), dtype=np.float32)
        full[:, self.labels_] = proba
        return full

    def weights_hash(self) -> str:
        digest = hashlib.sha1()
        for tree in self.forest_.estimators_:
            digest.update(tree.tree_.threshold.tobytes())
            digest.update(tree.tree_.feature.tobytes())
        return digest.hexdigest()


class ClassifierNetworkMatcher(TemplateClassifierMatcher):
    """``cn``: a torch MLP classifying per-vertex descriptors into template points.

    Parameters
    ----------
    hidden : tuple of int
        Hidden layer widths.
    epochs, lr, batch_size, weight_decay : training parameters (Adam).
    device : str
        ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
    """

    info = MethodInfo(name="cn",
                      summary="network classification of per-vertex descriptors into template points",
                      reference="after Wei et al., Dense human body correspondences using convolutional "
                      "networks, CVPR 2016")

    def __init__(self, feature: str = "wks", feature_params: dict | None = None,
                 n_classes: int = 500, ring: int = 1, seed: int = 0,
                 hidden: tuple[int, ...] = (256, 256), epochs: int = 60, lr: float = 1e-3,
                 batch_size: int = 256, weight_decay: float = 1e-4, device: str = "auto") -> None:
        super().__init__(feature, feature_params, n_classes, ring, seed)
        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.batch_size = batch_size
        self.weight_decay = weight_decay
        self.device = device

    def _device(self):
        import torch

        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)

    def _fit_classifier(self, X: np.ndarray, y: np.ndarray) -> None:
        import torch
        from torch import nn

        torch.manual_seed(self.seed)
        device = self._device()
        self.mean_ = X.mean(axis=0)
        self.std_ = X.std(axis=0) + 1e-8
        layers: list[nn.Module] = []
        width = X.shape[1]
        for h in self.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, len(self.classes_)))
        net = nn.Sequential(*layers).to(device)
        opt = torch.optim.Adam(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        Xt = torch.from_numpy((X - self.mean_) / self.std_).float().to(device)
        yt = torch.from_numpy(y).long().to(device)
        gen = torch.Generator().manual_seed(self.seed)
        self.loss_curve_ = []
        for _ in range(self.epochs):
            order = torch.randperm(len(yt), generator=gen).to(device)
            total = 0.0
            for start in range(0, len(yt), self.batch_size):
                idx = order[start:start + self.batch_size]
                loss = nn.functional.cross_entropy(net(Xt[idx]), yt[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            self.loss_curve_.append(total / len(yt))
        self.net_ = net.eval().cpu()

    def _predict_proba(self, X: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            logits = self.net_(torch.from_numpy((X - self.mean_) / self.std_).float())
            return torch.softmax(logits, dim=1).numpy()

    def weights_hash(self) -> str:
        digest = hashlib.sha1()
        for tensor in self.net_.state_dict().values():
            digest.update(tensor.numpy().tobytes())
        return digest.hexdigest()

