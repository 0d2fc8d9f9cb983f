"""PointNet (Qi et al., 2017) as the paper uses it: a small 3x3 transformation network (T-Net), then
kernel-1 convolutions of widths 64, 128, 256 giving per-point features (m x 256).

It also returns each block's output, which PointBackProp (saliency.py) averages; the DMoN pooling
(dmon.py) and the collision branch's max-pool (model.py) read the last one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F


def masked_max(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Max over the point axis (-2) of post-ReLU features, ignoring points whose mask is False.

    The features are >= 0, so filling absent points with 0 leaves the max over present points
    unchanged, and a set with no present point pools to 0 (a defined value for an empty scan).
    `mask=None` means every point is present.
    """
    if x.shape[-2] == 0:
        return x.new_zeros(x.shape[:-2] + x.shape[-1:])
    if mask is not None:
        x = x.masked_fill(~mask.unsqueeze(-1), 0.0)
    return x.amax(dim=-2)


def segment_max(x: torch.Tensor, segment: torch.Tensor, n_segments: int) -> torch.Tensor:
    """Max of post-ReLU rows x (P, C) per segment id (P,) -> (n_segments, C); an empty segment is 0
    (as masked_max pools an empty cloud)."""
    out = x.new_zeros(n_segments, x.shape[-1])
    index = segment.unsqueeze(-1).expand_as(x)
    return out.scatter_reduce(0, index, x, reduce="amax", include_self=True)


def _linear(layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    # Bypasses nn.Module.__call__, whose bookkeeping is a visible share of a 1500-point plan.
    return F.linear(x, layer.weight, layer.bias)


def _mlp(widths: Sequence[int], in_dim: int) -> nn.ModuleList:
    layers = nn.ModuleList()
    for width in widths:
        layers.append(nn.Linear(in_dim, width))
        in_dim = width
    return layers


class TNet(nn.Module):
    """Predicts a 3x3 matrix T from the cloud itself; the cloud is then multiplied by it (points @ T).

    Its output layer starts at zero, so T starts as the identity and training moves away from it.
    """

    def __init__(self, conv_widths: Sequence[int] = (64, 128), fc_widths: Sequence[int] = (64,)) -> None:
        super().__init__()
        self.convs = _mlp(conv_widths, 3)
        self.fcs = _mlp(fc_widths, conv_widths[-1])
        self.out = nn.Linear(fc_widths[-1], 9)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("identity", torch.eye(3).reshape(9), persistent=False)

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        x = points
        for conv in self.convs:
            x = torch.relu_(_linear(conv, x))
        x = masked_max(x, mask)
        for fc in self.fcs:
            x = torch.relu(_linear(fc, x))
        return (_linear(self.out, x) + self.identity).reshape(*x.shape[:-1], 3, 3)

    def forward_packed(self, points: torch.Tensor, cloud: torch.Tensor, n_clouds: int) -> torch.Tensor:
        """The same for clouds packed point by point: points (P, 3), cloud id (P,) -> (n_clouds, 3, 3)."""
        x = points
        for conv in self.convs:
            x = torch.relu_(_linear(conv, x))
        x = segment_max(x, cloud, n_clouds)
        for fc in self.fcs:
            x = torch.relu(_linear(fc, x))
        return (_linear(self.out, x) + self.identity).reshape(n_clouds, 3, 3)


class PointNetOutput(NamedTuple):
    features: torch.Tensor  # (..., m, 256): the last block's output
    intermediates: tuple[torch.Tensor, ...]  # P block outputs (..., m, C_i), the h_i of Algorithm 1
    transform: torch.Tensor  # (..., 3, 3) the T-Net's matrix


class PointNet(nn.Module):
    """T-Net then P = len(widths) blocks, each a kernel-1 1-D convolution and a ReLU.

    A kernel-1 Conv1d over points is the same per-point affine map as nn.Linear on the channel
    axis; Linear is used because on (m, C) row-major data it is one GEMM with no layout change.
    The T-Net's multiplication belongs to the first block ("sequences of feature transformations
    and 1D-CNN"), so h_1 is the first convolution's output on the transformed points.
    """

    def __init__(
        self,
        widths: Sequence[int] = (64, 128, 256),
        tnet_widths: Sequence[int] = (64, 128),
        tnet_fc_widths: Sequence[int] = (64,),
    ) -> None:
        super().__init__()
        self.tnet = TNet(tnet_widths, tnet_fc_widths)
        self.convs = _mlp(widths, 3)
        self.out_dim = widths[-1]

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None) -> PointNetOutput:
        """points (..., m, 3) in units of R; mask (..., m) bool or None (all present)."""
        transform = self.tnet(points, mask)
        first = self.convs[0]
        # (points @ T) W^T = points @ (T W^T): the 3x3 product is folded into the first convolution's
        # weights, so the cloud is read once instead of twice.
        x = torch.relu_((points @ (transform @ first.weight.t())).add_(first.bias))
        intermediates = [x]
        for conv in self.convs[1:]:
            # In place on the fresh GEMM output: saves one (m, C) allocation per block, and autograd
            # allows it (a linear map's backward does not need its output).
            x = torch.relu_(_linear(conv, x))
            intermediates.append(x)
        return PointNetOutput(x, tuple(intermediates), transform)

    def forward_packed(self, points: torch.Tensor, cloud: torch.Tensor, n_clouds: int) -> PointNetOutput:
        """The same network over clouds packed point by point, with no padding: points (P, 3) of
        n_clouds clouds, cloud (P,) the cloud id of each point. Returns per-point features (P, 256),
        per-point intermediates and the (n_clouds, 3, 3) transforms. Training uses it: a batch's
        scans fill about half of the slots its fullest one needs."""
        transform = self.tnet.forward_packed(points, cloud, n_clouds)
        first = self.convs[0]
        weight = (transform @ first.weight.t())[cloud]  # (P, 3, 64): each point's cloud's first layer
        x = torch.relu_(torch.bmm(points.unsqueeze(1), weight).squeeze(1).add_(first.bias))
        intermediates = [x]
        for conv in self.convs[1:]:
            x = torch.relu_(_linear(conv, x))
            intermediates.append(x)
        return PointNetOutput(x, tuple(intermediates), transform)
