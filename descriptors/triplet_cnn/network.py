"""The CNN of section 4.2 (Fig. 3) and the triplet loss of eq. 10.

Architecture, for a ``1 x 64 x 64`` input (the layer sizes of the paper, which its
authors' released code matches)::

    conv 3x3, 20  -> ReLU -> max-pool 2              (20 x 62 x 62 -> 20 x 31 x 31)
    conv 3x3, 20  -> ReLU -> max-pool 3, stride 2    (20 x 29 x 29 -> 20 x 14 x 14) [dropout]
    conv 3x3, 40  -> ReLU -> max-pool 2              (40 x 12 x 12 -> 40 x 6 x 6)
    conv 3x3, 40  -> ReLU -> max-pool 2              (40 x 4 x 4 -> 40 x 2 x 2)   [dropout]
    flatten                                           -> Z, 160-d

(ReLU and max-pooling are applied in the other order, which gives identical values.)

Parameters: 200 + 3,620 + 7,240 + 14,440 = 25,500. The triplet network is *one*
:class:`DescriptorCNN` applied to the anchor, positive and negative batches (three
weight-shared copies are the same module), so it holds exactly one parameter set.

This module imports torch; nothing imports it when ``shapebench`` is imported.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

DESCRIPTOR_DIM = 160
INPUT_SIZE = 64
TILE = INPUT_SIZE // 2  # one region's 32 x 32 matrix


class DescriptorCNN(nn.Module):
    """``F_theta`` of eq. 7: ``(batch, in_channels, 64, 64) -> (batch, 160)``.

    Parameters
    ----------
    in_channels : int
        Input channels (1 in the paper).
    dropout : float
        Dropout probability after the second and fourth convolutions (0 disables it;
        the authors' released code uses dropout there).
    l2_normalize : bool
        Divide ``Z`` by its Euclidean norm (not in the paper; no parameters). With it
        the margin ``alpha`` of eq. 10 is measured on the unit sphere, so the network
        cannot satisfy the margin by merely growing its outputs.
    signature_skip : bool
        Add a linear map of the image's first tile (``r_1``: with the ``improved``
        radii the point alone, so the binned signature of the point and its outer
        product) to ``Z``: a residual path for the point's own signature, which the
        ablations found carries most of the information (not in the paper;
        ``in_channels * 32 * 32 * 160 + 160`` parameters).
    """

    def __init__(self, in_channels: int = 1, dropout: float = 0.0,
                 l2_normalize: bool = False, signature_skip: bool = False) -> None:
        super().__init__()
        self.l2_normalize = bool(l2_normalize)
        self.skip = (nn.Linear(in_channels * TILE * TILE, DESCRIPTOR_DIM) if signature_skip
                     else None)
        self.conv1 = nn.Conv2d(in_channels, 20, 3)
        self.conv2 = nn.Conv2d(20, 20, 3)
        self.conv3 = nn.Conv2d(20, 40, 3)
        self.conv4 = nn.Conv2d(40, 40, 3)
        self.dropout = float(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        first_tile = x[:, :, :TILE, :TILE] if self.skip is not None else None
        # ReLU is monotone, so max-pool(ReLU(y)) == ReLU(max-pool(y)) exactly: pooling
        # first runs the ReLU on 4x fewer values (the first stage is memory-bound).
        x = F.relu(F.max_pool2d(self.conv1(x), 2))
        x = F.relu(F.max_pool2d(self.conv2(x), 3, stride=2))
        if self.dropout > 0:
            x = F.dropout(x, self.dropout, self.training)
        x = F.relu(F.max_pool2d(self.conv3(x), 2))
        x = F.relu(F.max_pool2d(self.conv4(x), 2))
        if self.dropout > 0:
            x = F.dropout(x, self.dropout, self.training)
        z = torch.flatten(x, 1)
        if first_tile is not None:
            z = z + self.skip(first_tile.reshape(first_tile.shape[0], -1))
        if self.l2_normalize:
            z = F.normalize(z.float(), dim=1, eps=1e-12)
        return z


class TripletNetwork(nn.Module):
    """The triplet network of Fig. 2: one CNN shared by the three branches.

    ``forward(anchor, positive, negative)`` runs the three batches through the same
    :attr:`cnn` in one call (concatenated) and returns the three descriptor batches.
    """

    def __init__(self, in_channels: int = 1, dropout: float = 0.0,
                 l2_normalize: bool = False, signature_skip: bool = False) -> None:
        super().__init__()
        self.cnn = DescriptorCNN(in_channels, dropout, l2_normalize, signature_skip)

    def forward(self, anchor: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        z = self.cnn(torch.cat([anchor, positive, negative], dim=0))
        return torch.chunk(z, 3, dim=0)  # type: ignore[return-value]


def triplet_distances(za: torch.Tensor, zp: torch.Tensor, zn: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """``d+`` and ``d-`` of eqs. 8-9, Euclidean, ``(batch,)`` each.

    A tiny constant (1e-12) under the square root keeps the gradient finite when two
    descriptors coincide; it changes distances by at most 1e-6.
    """
    d_pos = torch.sqrt(((za - zp) ** 2).sum(dim=1) + 1e-12)
    d_neg = torch.sqrt(((za - zn) ** 2).sum(dim=1) + 1e-12)
    return d_pos, d_neg


def triplet_loss(za: torch.Tensor, zp: torch.Tensor, zn: torch.Tensor, alpha: float = 0.5,
                 reduction: str = "mean") -> torch.Tensor:
    """Eq. 10: ``sum_t max(0, d+_t - d-_t + alpha)``.

    Parameters
    ----------
    za, zp, zn : (batch, d) tensors
        Descriptors of anchors, positives and negatives.
    alpha : float
        The margin (0.5 in the paper).
    reduction : {"mean", "sum", "none"}
        ``"sum"`` is eq. 10 literally; ``"mean"`` (= sum / batch) is what is optimised by
        default, the usual convention of Caffe and MatConvNet, so that the learning
        rate does not depend on the batch size.
    """
    d_pos, d_neg = triplet_distances(za.float(), zp.float(), zn.float())
    losses = torch.clamp(d_pos - d_neg + alpha, min=0.0)
    if reduction == "mean":
        return losses.mean()
    if reduction == "sum":
        return losses.sum()
    if reduction == "none":
        return losses
    raise ValueError(f"unknown reduction {reduction!r}; choose 'mean', 'sum' or 'none'")


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters (each shared tensor counted once)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def batch_negative_loss(za: torch.Tensor, zp: torch.Tensor, zn: torch.Tensor,
                        points: torch.Tensor, alpha: float = 0.5) -> torch.Tensor:
    """Eq. 10 against every negative the batch offers (not in the paper).

    The batch's triplets all have their positive on one shape (see
    :func:`shapebench.descriptors.triplet_cnn.training.grouped_order`), so every positive
    and negative of the batch is a point of that shape, and for anchor ``i`` each of them
    that lies more than ``R`` (3-D, hence more than ``R`` along the surface too) from
    anchor ``i``'s positive is a negative as valid as its own, ``R = r_neg * D`` the
    radius of the paper's negatives. The hinge ``max(0, d+_i - d-_ij + alpha)`` is
    averaged over all valid terms (a "batch all" triplet loss, Hermans, Beyer & Leibe
    2017). Averaging over the active terms only, as they also propose, diverged here:
    with the recipe's SGD (lr 0.02, momentum 0.9) the FAUST_r fits reached a NaN loss
    within ~400 steps. Each term's gradient is bounded as in eq. 10, so their mean over
    all valid terms is bounded like eq. 10's batch mean.

    Parameters
    ----------
    za, zp, zn : (b, d) tensors
        Descriptors of anchors, positives and negatives.
    points : (b, 2, 3) tensor
        3-D positions of each triplet's positive and negative, divided by ``R``.
    alpha : float
        The margin.

    Returns
    -------
    Scalar tensor.
    """
    za, zp, zn = za.float(), zp.float(), zn.float()
    b = za.shape[0]
    candidates = torch.cat([zp, zn])  # (2b, d)
    where = torch.cat([points[:, 0], points[:, 1]]).float()  # (2b, 3)
    d_all = torch.sqrt(((za[:, None, :] - candidates[None, :, :]) ** 2).sum(dim=2) + 1e-12)
    own = torch.arange(b, device=za.device)
    d_pos = d_all[own, own]  # candidate i is anchor i's positive: d+ of eqs. 8-9, (b,)
    valid = torch.cdist(points[:, 0].float(), where) > 1.0  # (b, 2b): far from the positive
    valid[own, b + own] = True  # a triplet's own negative always counts (eq. 10)
    terms = torch.clamp(d_pos[:, None] - d_all + alpha, min=0.0) * valid
    return terms.sum() / valid.sum()
