"""LightConvPoint's FKAConv, transcribed: the weight-compatibility oracle of :class:`pointfusion.nn.FKAConv`.

Source: LightConvPoint v0.2 (valeoai/LightConvPoint), ``lightconvpoint/nn/conv_fkaconv.py`` (class ``FKAConv``)
and ``lightconvpoint/nn/layer_base.py`` (class ``Conv``, the gather); the maths and how pointfusion departs from
it for masked batches: docs/fkaconv.md.

Letters (docs/conventions.md): B batch, N input points, M support points, K neighbours, S kernel elements (16 in
every FKAConv network), Cin/Cout channels, D = 3 coordinates. LightConvPoint's own code writes N for support
points and M (``kernel_size``) for kernel elements.

Contents:
    * ``LCPFKAConv``: LightConvPoint's ``FKAConv`` module, same parameter names, shapes and init. It works on
      already gathered, dense neighbourhoods.
    * ``lcp_gather`` / ``lcp_weights``: the gather of LightConvPoint's ``Conv`` wrapper, and the
      ``fkaconv`` weight dict of an ``LCPFKAConv``.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["LCPFKAConv", "lcp_gather", "lcp_weights"]


class LCPFKAConv(nn.Module):
    """LightConvPoint v0.2 ``FKAConv`` (``kernel_separation=False``, the only setting FKAConv uses).

    Parameters (names and shapes as in LightConvPoint, so its state dicts load with ``strict=True``):
    ``cv`` Conv2d(Cin, Cout, (1, S), bias=bias); ``norm_radius`` [1], a Parameter with
    ``requires_grad=False``, init 1, running mean with momentum 0.1; ``alpha``, ``beta`` [1], init 1;
    ``fc1`` Conv2d(D, S, 1), ``fc2`` and ``fc3`` Conv2d(2S, S, 1), all without bias; ``bn1``, ``bn2``
    InstanceNorm2d(S, affine=True). Modules are created in LightConvPoint's order, so under the same
    seed the default PyTorch init draws the same values.

    Args:
        in_channels: Cin.
        out_channels: Cout.
        kernel_size: S, the number of kernel elements.
        bias: whether ``cv`` has a bias (LightConvPoint default: False).
        dim: D, the spatial dimension.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 16, bias: bool = False,
                 dim: int = 3):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.bias = bias
        self.dim = dim

        # pointfusion.nn.FKAConv builds the same modules in the same order (weight compatibility); transcribed here
        # from LightConvPoint, not shared, so that the oracle stays independent of the product it checks.
        self.cv = nn.Conv2d(in_channels, out_channels, (1, kernel_size), bias=bias)

        self.norm_radius_momentum = 0.1
        self.norm_radius = nn.Parameter(torch.ones(1), requires_grad=False)
        self.alpha = nn.Parameter(torch.ones(1))
        self.beta = nn.Parameter(torch.ones(1))

        self.fc1 = nn.Conv2d(dim, kernel_size, 1, bias=False)
        self.fc2 = nn.Conv2d(2 * kernel_size, kernel_size, 1, bias=False)
        self.fc3 = nn.Conv2d(2 * kernel_size, kernel_size, 1, bias=False)
        self.bn1 = nn.InstanceNorm2d(kernel_size, affine=True)
        self.bn2 = nn.InstanceNorm2d(kernel_size, affine=True)

    def forward(self, x: Tensor, pos: Tensor, support: Tensor) -> Tensor:
        """Computes the features of the support points.

        In training mode ``norm_radius`` is updated in place before it is used, as in LightConvPoint.

        Args:
            x: [B, Cin, M, K] float, features of the K neighbours of each support point.
            pos: [B, D, M, K] float, coordinates of those neighbours.
            support: [B, D, M] float, coordinates of the support points.

        Returns:
            [B, Cout, M] float. (LightConvPoint also returns ``support`` unchanged; dropped here.)
        """
        pts = pos - support.unsqueeze(3)

        # The distances carry no gradient: the distance weights only train alpha and beta.
        distances = torch.sqrt((pts.detach() ** 2).sum(1))

        if self.training:
            mean_radius = distances.max(2)[0].mean()
            self.norm_radius.data = (
                self.norm_radius.data * (1 - self.norm_radius_momentum)
                + mean_radius * self.norm_radius_momentum
            )

        pts = pts / self.norm_radius

        # Weights from the raw distances (not divided by the radius), rescaled to sum to K.
        distance_weight = torch.sigmoid(-self.alpha * distances + self.beta)
        distance_weight_s = distance_weight.sum(2, keepdim=True)
        distance_weight_s = distance_weight_s + (distance_weight_s == 0) + 1e-6
        distance_weight = (distance_weight / distance_weight_s * distances.shape[2]).unsqueeze(1)

        mat = F.relu(self.bn1(self.fc1(pts)))
        mp1 = torch.max(mat * distance_weight, dim=3, keepdim=True)[0].expand(
            (-1, -1, -1, mat.shape[3])
        )
        mat = torch.cat([mat, mp1], dim=1)
        mat = F.relu(self.bn2(self.fc2(mat)))
        mp2 = torch.max(mat * distance_weight, dim=3, keepdim=True)[0].expand(
            (-1, -1, -1, mat.shape[3])
        )
        mat = torch.cat([mat, mp2], dim=1)
        mat = F.relu(self.fc3(mat)) * distance_weight

        features = torch.matmul(x.transpose(1, 2), mat.permute(0, 2, 3, 1)).transpose(1, 2)
        return self.cv(features).squeeze(3)


def lcp_gather(t: Tensor, idx: Tensor) -> Tensor:
    """Gathers per-neighbour values like LightConvPoint's ``Conv.batched_index_select``.

    Args:
        t: [B, C, N] tensor.
        idx: [B, M, K] int64, every entry in [0, N).

    Returns:
        [B, C, M, K] tensor, ``out[b, :, m, k] = t[b, :, idx[b, m, k]]``.
    """
    B, C, _ = t.shape
    flat = idx.reshape(B, 1, -1).expand(B, C, -1)
    return torch.gather(t, 2, flat).reshape(B, C, *idx.shape[1:])


def lcp_weights(module: nn.Module) -> dict[str, Optional[Tensor]]:
    """Returns the ``fkaconv`` weight dict of an ``LCPFKAConv`` (or of a LightConvPoint ``FKAConv``).

    The entries are views of the module's parameters, so gradients through ``fkaconv`` reach
    ``module``'s ``.grad`` fields.

    Args:
        module: an ``LCPFKAConv``.

    Returns:
        dict with fc1 [S, D], fc2 [S, 2S], fc3 [S, 2S], bn1_weight, bn1_bias, bn2_weight, bn2_bias [S],
        alpha, beta, norm_radius [1], cv_weight [Cout, Cin, S] and cv_bias [Cout] or None.
    """
    return {
        "fc1": module.fc1.weight.flatten(1),
        "fc2": module.fc2.weight.flatten(1),
        "fc3": module.fc3.weight.flatten(1),
        "bn1_weight": module.bn1.weight,
        "bn1_bias": module.bn1.bias,
        "bn2_weight": module.bn2.weight,
        "bn2_bias": module.bn2.bias,
        "alpha": module.alpha,
        "beta": module.beta,
        "norm_radius": module.norm_radius,
        "cv_weight": module.cv.weight.squeeze(2),
        "cv_bias": module.cv.bias,
    }
