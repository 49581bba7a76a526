"""Test-only stand-ins for the trainer mechanics: a tiny model with PointFusion's forward interface and an
index-addressed dataset. They keep the checkpoint/resume/DDP tests fast and independent of the ops; the real
model and synthetic data are exercised in the tests marked as needing them."""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class StandInConfig:
    channels: int = 4


class StandInDepthModel(nn.Module):
    """TEST STAND-IN, not Point-Fusion: conv + BatchNorm2d on RGB and a sparse-depth channel, two output scales.

    ``forward(rgb [B,3,H,W], points [B,N,3], intrinsics [B,3,3], *, lengths=None) -> dict`` like PointFusion's
    (``depth``, ``confidence``, ``multiscale`` finest first on a grid padded to a multiple of 2).
    """

    def __init__(self, config: StandInConfig | None = None):
        super().__init__()
        self.config = config or StandInConfig()
        c = self.config.channels
        self.conv1 = nn.Conv2d(4, c, 3, padding=1)
        self.bn = nn.BatchNorm2d(c)
        self.head = nn.Conv2d(c, 1, 3, padding=1)
        self.head_half = nn.Conv2d(c, 1, 3, padding=1)
        self.point_gain = nn.Parameter(torch.tensor(0.1))

    def forward(self, rgb, points, intrinsics, *, lengths=None):
        B, _, H, W = rgb.shape
        Hp, Wp = H + H % 2, W + W % 2
        N = points.shape[1]
        lengths = torch.full((B,), N, dtype=torch.long) if lengths is None else lengths
        valid = torch.arange(N, device=rgb.device)[None] < lengths[:, None]
        z = torch.where(valid, points[..., 2], torch.zeros_like(points[..., 2]))
        mean_z = z.sum(1) / lengths.clamp_min(1)
        x = torch.cat([F.pad(rgb, (0, Wp - W, 0, Hp - H)), mean_z.view(B, 1, 1, 1).expand(B, 1, Hp, Wp)], 1)
        f = torch.relu(self.bn(self.conv1(x)))
        d0 = F.softplus(self.head(f)) + self.point_gain * mean_z.view(B, 1, 1, 1) + 0.5
        d1 = F.softplus(self.head_half(F.avg_pool2d(f, 2))) + 0.5
        return {"depth": d0[..., :H, :W], "confidence": torch.ones_like(d0[..., :H, :W]), "multiscale": [d0, d1],
                "unit": torch.ones(B)}


class StandInStream(torch.utils.data.Dataset):
    """TEST STAND-IN for the synthetic training stream: item g is a function of g only."""

    def __init__(self, size=(12, 14), max_points=7):
        self.size, self.max_points = size, max_points

    def __len__(self):
        return 1 << 62

    def __getitem__(self, g):
        gen = torch.Generator().manual_seed(1000 + int(g))
        H, W = self.size
        rgb = torch.rand(3, H, W, generator=gen)
        yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32),
                                indexing="ij")
        depth = (1.0 + 0.1 * xx + 0.05 * yy + rgb[0])[None]
        depth[:, 0, 0] = 0.0  # a hole
        n = int(torch.randint(0, self.max_points + 1, (1,), generator=gen))
        K = torch.tensor([[10.0, 0, (W - 1) / 2], [0, 10.0, (H - 1) / 2], [0, 0, 1]])
        pts = torch.rand(n, 3, generator=gen) + torch.tensor([0.0, 0.0, 1.0])
        return {"rgb": rgb, "depth": depth, "intrinsics": K, "points": pts, "index": int(g)}
