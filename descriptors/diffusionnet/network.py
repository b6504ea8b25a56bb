"""DiffusionNet (Sharp, Attaiki, Crane, Ovsjanikov, ACM TOG 2022) in torch.

A stack of blocks, each: learned diffusion (one learned time per channel, in the spectral
basis), spatial-gradient features of the diffused signal, and a per-vertex MLP on
``[x, diffused x, gradient features]`` with a residual connection. Input and output are
linear layers. All per-vertex: a shape of any vertex count goes through the same weights.

Shapes are given as :class:`ShapeTensors` (from
:class:`~shapebench.descriptors.diffusionnet.operators.ShapeOperators`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class ShapeTensors:
    """Operators of one shape as float32 tensors: ``evals (k,)``, ``evecs (n, k)``,
    ``mass (n,)``, ``gradient (2 n, n)`` sparse COO."""

    evals: torch.Tensor
    evecs: torch.Tensor
    mass: torch.Tensor
    gradient: torch.Tensor

    @classmethod
    def from_operators(cls, ops, device: torch.device | str = "cpu") -> ShapeTensors:
        g = ops.gradient.tocoo()
        idx = torch.from_numpy(np.vstack([g.row, g.col]).astype(np.int64))
        grad = torch.sparse_coo_tensor(idx, torch.from_numpy(g.data.astype(np.float32)),
                                       g.shape, check_invariants=False).coalesce()
        return cls(evals=torch.from_numpy(ops.evals.astype(np.float32)).to(device),
                   evecs=torch.from_numpy(ops.evecs.astype(np.float32)).to(device),
                   mass=torch.from_numpy(ops.mass.astype(np.float32)).to(device),
                   gradient=grad.to(device))

    @property
    def n_vertices(self) -> int:
        return int(self.mass.shape[0])


class LearnedTimeDiffusion(nn.Module):
    """Heat diffusion of each channel for its own learned time, spectrally.

    ``x_t = Phi diag(exp(-lambda t_c)) Phi^T M x`` per channel ``c``; times kept >= 1e-8.
    """

    def __init__(self, channels: int, init_time: float = 0.0) -> None:
        super().__init__()
        self.time = nn.Parameter(torch.full((channels,), float(init_time)))

    def forward(self, x: torch.Tensor, shape: ShapeTensors) -> torch.Tensor:
        t = torch.clamp(self.time, min=1e-8)
        spec = shape.evecs.T @ (shape.mass[:, None] * x)  # (k, C)
        spec = spec * torch.exp(-shape.evals[:, None] * t[None, :])
        return shape.evecs @ spec


class SpatialGradientFeatures(nn.Module):
    """Rotation-invariant gradient features: ``tanh(<g_c, (A g)_c>)`` per channel.

    ``g`` is the per-vertex tangent gradient of each channel, as a complex number in the
    vertex frame; ``A`` is a learned complex ``C x C`` matrix (real and imaginary parts).
    The dot product of a gradient with a learned complex-linear combination of the
    gradients does not change when a vertex frame rotates about its normal.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.a_re = nn.Linear(channels, channels, bias=False)
        self.a_im = nn.Linear(channels, channels, bias=False)

    def forward(self, gx: torch.Tensor, gy: torch.Tensor) -> torch.Tensor:
        bx = self.a_re(gx) - self.a_im(gy)
        by = self.a_re(gy) + self.a_im(gx)
        return torch.tanh(gx * bx + gy * by)


class DiffusionNetBlock(nn.Module):
    """Diffusion + gradient features + per-vertex MLP, with a residual connection."""

    def __init__(self, width: int, hidden: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.diffusion = LearnedTimeDiffusion(width)
        self.gradient_features = SpatialGradientFeatures(width)
        self.mlp = nn.Sequential(nn.Linear(3 * width, hidden), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(hidden, width))

    def forward(self, x: torch.Tensor, shape: ShapeTensors) -> torch.Tensor:
        n = x.shape[0]
        diffused = self.diffusion(x, shape)
        with torch.autocast(device_type=x.device.type, enabled=False):  # sparse: float32
            grad = torch.sparse.mm(shape.gradient, diffused.float())  # (2 n, C)
        feats = self.gradient_features(grad[:n], grad[n:])
        return x + self.mlp(torch.cat([x, diffused, feats], dim=1))


class DiffusionNet(nn.Module):
    """``(n, in_dim)`` per-vertex features -> ``(n, out_dim)`` descriptors.

    Parameters
    ----------
    in_dim, out_dim : int
    width : int
        Channels inside the blocks (128 in the paper).
    n_blocks : int
        Number of blocks (4 in the paper).
    dropout : float
    l2_normalize : bool
        Unit-length outputs (used with the contrastive loss, whose similarity is the cosine).
    """

    def __init__(self, in_dim: int, out_dim: int = 128, width: int = 128, n_blocks: int = 4,
                 dropout: float = 0.0, l2_normalize: bool = False) -> None:
        super().__init__()
        self.l2_normalize = l2_normalize
        self.first = nn.Linear(in_dim, width)
        self.blocks = nn.ModuleList([DiffusionNetBlock(width, width, dropout)
                                     for _ in range(n_blocks)])
        self.last = nn.Linear(width, out_dim)

    def forward(self, x: torch.Tensor, shape: ShapeTensors) -> torch.Tensor:
        h = self.first(x)
        for block in self.blocks:
            h = block(h, shape)
        out = self.last(h)
        if self.l2_normalize:
            out = nn.functional.normalize(out.float(), dim=1)
        return out
