"""``pointfusion.nn.FKAConv``: drop-in FKAConv layer, weight-compatible with LightConvPoint v0.2."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from ..ops.fkaconv import fkaconv
from ..ops.knn import knn


class FKAConv(nn.Module):
    """FKAConv (Boulch et al., ACCV 2020) exactly as LightConvPoint v0.2 computes it, on the fused kernels.

    Weight compatibility: the state dict has LightConvPoint's ``FKAConv`` keys and shapes -- ``cv.weight``
    [Cout, Cin, 1, S] (+ ``cv.bias`` [Cout] if ``bias``), ``fc1.weight`` [S, 3, 1, 1], ``fc2.weight`` and
    ``fc3.weight`` [S, 2S, 1, 1], ``bn1.*``/``bn2.*`` (InstanceNorm2d(S, affine=True): ``weight``, ``bias``
    [S]), ``alpha``, ``beta`` and ``norm_radius`` [1] -- so LightConvPoint state dicts load with
    ``strict=True`` and give the same outputs, train and eval, running-radius update included. Submodules are
    created in LightConvPoint's order, so the same seed gives the same initial weights. ``norm_radius`` is a
    buffer here (LightConvPoint: a Parameter with ``requires_grad=False``; same key and shape), so it is not
    handed to optimisers and DDP broadcasts it. In training mode it is updated with momentum 0.1 before use:
    R <- 0.9 R + 0.1 mean over support points of the max neighbour distance.

    Variable-length batches: padded (beyond ``lengths`` / ``support_lengths``) and non-finite points are
    excluded everywhere (neighbourhoods, InstanceNorm statistics, radius update); idx entries of -1 are missing
    neighbours. See :func:`pointfusion.ops.fkaconv` for the exact rules (weights renormalised to the number of
    valid neighbours; a support point without valid neighbour outputs 0).

    Args:
        in_channels: Cin.
        out_channels: Cout.
        kernel_size: S, the number of kernel elements (16 in every FKAConv network; the CUDA kernels need 16).
        neighbors: K for the default neighbourhoods (kNN of each support point, itself included).
        bias: whether the mixing ``cv`` has a bias (LightConvPoint default False).

    Shapes (channel-first like LightConvPoint): ``forward(x [B, Cin, N], pos [B, 3, N], support [B, 3, M] =
    pos, idx [B, M, K] int64 = kNN, *, lengths int64 [B] = None, support_lengths int64 [B] = None)`` returns
    [B, Cout, M]. ``support_lengths`` defaults to ``lengths`` when ``support`` is not given. Dtypes: ``pos``
    and ``support`` float32/float64; ``x`` any floating dtype; see :func:`pointfusion.ops.fkaconv` for autocast.

    Example:
        >>> conv = pointfusion.nn.FKAConv(64, 128)
        >>> y = conv(x, pos)                               # x [B, 64, N], pos [B, 3, N] -> y [B, 128, N]
        >>> conv.load_state_dict(lcp_fkaconv.state_dict())  # a LightConvPoint FKAConv(64, 128, 16)
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 16, neighbors: int = 16,
                 bias: bool = False):
        super().__init__()
        for name, v in (("in_channels", in_channels), ("out_channels", out_channels),
                        ("kernel_size", kernel_size), ("neighbors", neighbors)):
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"pointfusion.nn.FKAConv: {name} must be a positive int, got {v!r}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.neighbors = neighbors
        self.bias = bias

        # LightConvPoint's creation order (same RNG draws under the same seed).
        self.cv = nn.Conv2d(in_channels, out_channels, (1, kernel_size), bias=bias)
        self.norm_radius_momentum = 0.1
        self.register_buffer("norm_radius", torch.ones(1))
        self.alpha = nn.Parameter(torch.ones(1))
        self.beta = nn.Parameter(torch.ones(1))
        self.fc1 = nn.Conv2d(3, kernel_size, 1, bias=False)
        self.fc2 = nn.Conv2d(2 * kernel_size, kernel_size, 1, bias=False)
        self.fc3 = nn.Conv2d(2 * kernel_size, kernel_size, 1, bias=False)
        self.bn1 = nn.InstanceNorm2d(kernel_size, affine=True)
        self.bn2 = nn.InstanceNorm2d(kernel_size, affine=True)

    def weights(self) -> dict[str, Optional[Tensor]]:
        """The :func:`pointfusion.ops.fkaconv` weight dict: views of this module's parameters and buffer."""
        return {
            "fc1": self.fc1.weight, "fc2": self.fc2.weight, "fc3": self.fc3.weight,
            "bn1_weight": self.bn1.weight, "bn1_bias": self.bn1.bias,
            "bn2_weight": self.bn2.weight, "bn2_bias": self.bn2.bias,
            "alpha": self.alpha, "beta": self.beta, "norm_radius": self.norm_radius,
            "cv_weight": self.cv.weight, "cv_bias": self.cv.bias,
        }

    def forward(self, x: Tensor, pos: Tensor, support: Optional[Tensor] = None, idx: Optional[Tensor] = None, *,
                lengths: Optional[Tensor] = None, support_lengths: Optional[Tensor] = None) -> Tensor:
        if support is None:
            support = pos
            if support_lengths is None:
                support_lengths = lengths
        if idx is None:
            with torch.no_grad():  # indices only; the distances of the kNN are not used
                idx = knn(support.transpose(1, 2), pos.transpose(1, 2), self.neighbors,
                          queries_lengths=support_lengths, points_lengths=lengths).idx
        out, radius = fkaconv(x, pos, support, idx, self.weights(), lengths=lengths,
                              support_lengths=support_lengths, training=self.training,
                              momentum=self.norm_radius_momentum, eps=self.bn1.eps)
        if self.training:
            with torch.no_grad():
                self.norm_radius.copy_(radius)
        return out

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"neighbors={self.neighbors}, bias={self.bias}")
