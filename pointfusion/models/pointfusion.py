"""The Point-Fusion network (Huynh et al., ICCV 2021, §3): RGB image + sparse 3D points -> dense metric depth.

Where the paper is silent (channels per scale, wiring between Fusion-Nets, how the confidence corrects depth),
the choices below are ours; docs/architecture.md draws the result with channels and parameter counts.

Data flow (S = number of Fusion-Nets, default 5; scale s has resolution H / 2^s, s = 0 is full resolution):

1. Scale normalisation. Valid points (in front of the camera, inside the image, finite) are compacted to the
   front with updated lengths. The depth unit u is the median depth of each sample's valid points (1 when it
   has none), so the network sees depths / u and predicts depth / u: scaling all points by a factor scales the
   predicted depth by that factor, and with no points the model predicts metric depth from the image alone.
   For FKAConv the points are centred on their mean and scaled into the unit sphere per sample (paper §4).
2. Stem: points -> sparse depth map (z-buffer) -> two convs; RGBD (rgb + sparse depth) -> two convs;
   concatenated. A light image pyramid of stride-2 convs gives features at every scale.
3. Fusion-Nets from the coarsest scale to the finest. Fusion-Net s takes the pyramid features at scale s, and
   (except the first) the upsampled features and depth of Fusion-Net s+1. Its parts:
   - Encoder E: two 2D branches (stride-1 conv; stride-2 conv -> conv -> upsample), summed; a 3D branch
     (gather features at the points' pixels at this scale -> two FKAConv layers over the points' kNN ->
     scatter back into an empty map); 2D + 3D summed -> conv -> + input (residual).
   - Confidence predictor C: three convs + sigmoid -> c in (0, 1).
   - Decoder D: two convs with a residual -> features f and an initial (log-)depth d0.
   - The confidence corrects both: f <- c * f + f_prev (the previous scale's upsampled features, residual),
     and the initial depth is blended with the previous scale's depth: d0 <- c * d0 + (1 - c) * d_prev.
   - Refinement R: two convs with a residual on [f, d0] -> depth at this scale.
4. The finest Fusion-Net's depth is the output; all scales' depths are returned (finest first) for the
   multi-scale loss.

Depths are handled as log(depth / u) inside the network, so the output is positive and the confidence blend is
a geometric mean in depth space.

Downsampling is by stride-2 3x3 convolutions, whose output pixel i sits on input pixel 2i, so per-scale
intrinsics use ``scale_intrinsics(..., mode="stride")`` and upsampling maps coarse pixel i to fine pixel 2i.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import ops
from ..nn import FKAConv
from .config import PointFusionConfig

__all__ = ["PointFusion", "PointFusionConfig", "FusionNet", "PointBranch", "GUIDANCE_CHANNELS"]


def conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def cat_channels(maps: list[Tensor]) -> Tensor:
    """``torch.cat(maps, 1)`` of [B, C_i, H, W] maps, in the first map's layout when that is channels-last.

    A model moved to channels-last (:func:`pointfusion.load_model` does it on the CPU, where oneDNN's convolutions
    are faster in it: the shipped small model at 228x304 on 2 AVX2 cores 98 -> 73 ms without points, 138 -> 120 ms
    with 500; docs/results.md, session 15) makes channels-last feature maps, but a 1-channel map (a depth) has both
    layouts' strides and then torch.cat falls back to NCHW, which the next convolution would convert back: a full
    copy per layer. Training stays NCHW (the trainer does not convert): there channels-last is no faster on the CPU and
    BatchNorm's batch statistics in it differ from NCHW by ~2e-4 relative."""
    first = maps[0]
    if first.is_contiguous() or not first.is_contiguous(memory_format=torch.channels_last):
        return torch.cat(maps, 1)
    return torch.cat([_nhwc_strides(m) for m in maps], 1)


def _nhwc_strides(m: Tensor) -> Tensor:
    """``m`` [B, C, H, W] with channels-last strides; for C = 1 a view (the same bytes; ``contiguous`` would keep
    the NCHW strides, which torch.cat reads as NCHW)."""
    if m.shape[1] == 1:
        B, _, H, W = m.shape
        return m.reshape(B, H, W, 1).permute(0, 3, 1, 2)
    return m.contiguous(memory_format=torch.channels_last)


def upsample_stride(x: Tensor, size: tuple[int, int]) -> Tensor:
    """Upsampling consistent with stride-2 downsampling: coarse pixel i lands on fine pixel 2i (bilinear in
    between, replicated past the last coarse pixel)."""
    h, w = x.shape[-2:]
    y = F.interpolate(x, size=(2 * h - 1, 2 * w - 1), mode="bilinear", align_corners=True) if h > 1 or w > 1 else x
    y = F.pad(y, (0, size[1] - y.shape[-1], 0, size[0] - y.shape[-2]), mode="replicate")
    return y[..., : size[0], : size[1]]


class PointBranch(nn.Module):
    """The 3D branch of a Fusion-Net encoder: image features at the points -> two FKAConv -> back to the grid.

    With ``depth_feature`` each point also carries its own log(depth / unit), so that FKAConv can pass metric
    depth between neighbours (the image features at a pixel know nothing of the depth measured there).
    """

    def __init__(self, channels: int, hidden: int, kernel_size: int, neighbors: int, depth_feature: bool = False):
        super().__init__()
        self.depth_feature = depth_feature
        self.conv1 = FKAConv(channels + int(depth_feature), hidden, kernel_size=kernel_size, neighbors=neighbors)
        self.conv2 = FKAConv(hidden, channels, kernel_size=kernel_size, neighbors=neighbors)
        self.act = nn.LeakyReLU(0.1, inplace=True)

    def forward(self, feat: Tensor, pix: Tensor, pos: Tensor, idx: Tensor, lengths: Tensor,
                logz: Optional[Tensor] = None, sub: Optional[Tensor] = None,
                spread: Optional[Tensor] = None) -> Tensor:
        """``pix`` [B, N] every point's pixel; the convolutions run on the points ``sub`` [B, M] picks (all when
        None; ``pos``, ``idx``, ``lengths``, ``logz`` are theirs) and point n gets the result of subset point
        ``spread[b, n]`` (its nearest) before the scatter, so every pixel with a point gets 3D features."""
        x = ops.gather_from_image(feat, pix if sub is None else torch.gather(pix, 1, sub))  # [B, C, M]
        if self.depth_feature:
            x = torch.cat([x, logz.unsqueeze(1).to(x.dtype)], 1)           # [B, C + 1, M]
        x = self.act(self.conv1(x, pos, idx=idx, lengths=lengths, support_lengths=lengths))
        x = self.act(self.conv2(x, pos, idx=idx, lengths=lengths, support_lengths=lengths))
        if spread is not None:
            x = torch.gather(x, 2, spread.unsqueeze(1).expand(-1, x.shape[1], -1))  # [B, C, N]
        return ops.scatter_to_image(x, pix, feat.shape[-2:], reduce="mean")  # [B, C, H, W], 0 where no point


def _repeats(points: Tensor) -> Tensor:
    """[B, N] bool: the point equals (x, y and z) a point of lower index in its cloud. Stable sorts by z, y, then x
    bring equal points together with the lowest index first."""
    B, N = points.shape[:2]
    order = torch.arange(N, device=points.device).expand(B, N)
    for c in (2, 1, 0):
        key = torch.gather(points[..., c], 1, order)
        order = torch.gather(order, 1, torch.sort(key, dim=1, stable=True).indices)
    p = torch.gather(points, 1, order.unsqueeze(-1).expand(B, N, 3))
    same = torch.zeros(B, N, dtype=torch.bool, device=points.device)
    same[:, 1:] = (p[:, 1:] == p[:, :-1]).all(-1)
    return torch.zeros_like(same).scatter(1, order, same)


class FusionNet(nn.Module):
    """One Fusion-Net: encoder (2D + 3D branches), confidence predictor, decoder, refinement."""

    def __init__(self, cin: int, channels: int, point_channels: int, cfg: PointFusionConfig):
        super().__init__()
        c = channels
        self.inp = conv_bn_relu(cin, c)
        self.branch_full = conv_bn_relu(c, c)
        self.branch_half = nn.Sequential(conv_bn_relu(c, c, stride=2), conv_bn_relu(c, c))
        self.points = (PointBranch(c, point_channels, cfg.kernel_size, cfg.neighbors, cfg.point_depth_feature)
                       if cfg.use_3d_branch else None)
        self.fuse = conv_bn_relu(c, c)
        self.confidence = nn.Sequential(conv_bn_relu(c, c // 2), conv_bn_relu(c // 2, c // 4),
                                        nn.Conv2d(c // 4, 1, 3, 1, 1)) if cfg.use_confidence else None
        self.decoder = nn.Sequential(conv_bn_relu(c, c), nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c))
        self.depth0 = nn.Conv2d(c, 1, 3, 1, 1)
        self.refine = nn.Sequential(conv_bn_relu(c + 1, c), nn.Conv2d(c, 1, 3, 1, 1))
        if cfg.prior == "fill":
            # the depth heads predict a residual on the fill: starting at zero, the untrained model is the fill
            for head in (self.depth0, self.refine[-1]):
                nn.init.zeros_(head.weight)
                nn.init.zeros_(head.bias)

    def forward(self, x: Tensor, prev_feat: Optional[Tensor], prev_logd: Optional[Tensor], pix: Optional[Tensor],
                pos, idx, lengths, logz: Optional[Tensor] = None, sub: Optional[Tensor] = None,
                spread: Optional[Tensor] = None):
        x = self.inp(x)
        # encoder
        e = self.branch_full(x) + upsample_stride(self.branch_half(x), x.shape[-2:])
        if self.points is not None and pix is not None:
            e = e + self.points(x, pix, pos, idx, lengths, logz, sub, spread)
        e = self.fuse(e) + x
        # confidence
        c = torch.sigmoid(self.confidence(e)) if self.confidence is not None else None
        # decoder
        f = F.relu(self.decoder(e) + e)
        logd0 = self.depth0(f)
        if c is not None:
            f = c * f
            if prev_logd is not None:
                logd0 = c * logd0 + (1 - c) * prev_logd
        if prev_feat is not None:
            f = f + prev_feat
        # refinement
        logd = logd0 + self.refine(cat_channels([f, logd0]))
        return f, logd, c


# Points are assigned to pixels by rounding their projections. Points taken from a pixel grid (depth maps, projected
# LiDAR, the evaluation's draws) land exactly on half-pixel ties at the stride-2 scales, where a float's last bit
# picks the pixel, so a 1 um move changed the output by up to 2%. Shifting every scale's principal point by this
# fraction of a pixel moves the ties off such lattices (the fill's sectors do the same, docs/ops_densify.md).
TIE_BREAK_PX = (2.0 ** -7, 2.0 ** -8)

IMAGE_CHANNELS = 3
"""Input channels of ``image_guidance``: the RGB image at each scale."""

GUIDANCE_CHANNELS = 4
"""Per-scale guidance of the fill model: log fill, log sparse depth (0 without a point), point mask, log(1 + distance
to the nearest point in pixels of that scale)."""


class PointFusion(nn.Module):
    """Point-Fusion: ``forward(rgb, points, intrinsics, *, lengths=None) -> dict(depth, gate, multiscale)``.

    ``PointFusion()`` is the fill-refining default (``prior="fill"``, see :class:`PointFusionConfig`);
    ``PointFusion.paper()`` the paper's network.

    Args of forward:
        rgb: [B, 3, H, W] float in [0, 1]; any H x W (padded to a multiple of 2^(S-1) inside, cropped back).
        points: [B, N, 3] camera frame (x right, y down, z forward), any unit; N may be 0.
        intrinsics: [B, 3, 3] (or [3, 3]) of the rgb grid, pixel centres at integer coordinates.
        lengths: optional int64 [B], valid points per sample (default N).

    Returns:
        dict with ``depth`` [B, 1, H, W] (the points' unit, positive), ``gate`` [B, 1, H, W] in (0, 1) (the finest
        Fusion-Net's confidence: how far it trusts its own depth over the coarser scale's; ones when the confidence
        predictor is off; not an error estimate, which :func:`pointfusion.inference.depth_confidence` gives),
        ``multiscale`` list of S depth maps [B, 1, H_s, W_s] of the padded grid, finest first, ``unit`` [B] the
        depth unit used (median valid point depth or 1) and, for the fill model, ``fill`` [B, 1, H, W] the dense
        fill the network refined (0 where a sample has no point).
    """

    def __init__(self, config: Optional[PointFusionConfig] = None, **overrides):
        super().__init__()
        names = {f.name for f in dataclasses.fields(PointFusionConfig)}
        for k in overrides:
            if k not in names:
                raise ValueError(f"PointFusion: unknown config option {k!r}")
        # a copy (deep: the caller's config and its containers are never changed, nor shared with self.config)
        cfg = dataclasses.replace(copy.deepcopy(config) if config is not None else PointFusionConfig(), **overrides)
        if not 2 <= cfg.num_fusion_nets <= 6:
            raise ValueError(f"PointFusion: num_fusion_nets must be in [2, 6], got {cfg.num_fusion_nets}")
        if cfg.prior not in ("fill", "none"):
            raise ValueError(f"PointFusion: prior must be 'fill' or 'none', got {cfg.prior!r}")
        if cfg.fill_sectors not in (1, 4, 8):
            raise ValueError(f"PointFusion: fill_sectors must be 1, 4 or 8, got {cfg.fill_sectors}")
        self.config = cfg
        chans = cfg.scaled(cfg.channels)
        pchans = cfg.scaled(cfg.point_channels)
        stem = max(8, int(round(cfg.stem_channels * cfg.width)))
        sparse_ch = GUIDANCE_CHANNELS if self.uses_fill else 2
        self.stem_sparse = nn.Sequential(conv_bn_relu(sparse_ch, stem // 2), conv_bn_relu(stem // 2, stem // 2))
        self.stem_rgbd = nn.Sequential(conv_bn_relu(3 + sparse_ch, stem // 2), conv_bn_relu(stem // 2, stem // 2))
        self.pyramid = nn.ModuleList()
        cin = stem
        for s, c in enumerate(chans):
            self.pyramid.append(conv_bn_relu(cin, c, stride=1 if s == 0 else 2))
            cin = c
        self.nets = nn.ModuleList()
        guide = GUIDANCE_CHANNELS if self.uses_fill and cfg.guidance else 0
        for s in range(cfg.num_fusion_nets):
            coarsest = s == cfg.num_fusion_nets - 1  # no previous Fusion-Net feeds it
            extra = (0 if coarsest else chans[s + 1] + 1) + guide + (IMAGE_CHANNELS if cfg.image_guidance else 0)
            self.nets.append(FusionNet(chans[s] + extra, chans[s], pchans[s], cfg))
        self.feat_proj = nn.ModuleList(nn.Conv2d(chans[s + 1], chans[s], 1) for s in range(cfg.num_fusion_nets - 1))
        if cfg.image_guidance:
            with torch.no_grad():
                for net in self.nets:
                    net.inp[0].weight[:, -IMAGE_CHANNELS:] = 0

    def load_grown_state_dict(self, state: dict) -> None:
        """Loads the weights of this network without ``image_guidance`` (a checkpoint trained before it was on):
        each Fusion-Net's input convolution gets the saved weights for its first input channels and zeros for
        the image's, so this network computes exactly what the saved one did. Other differences raise."""
        own = self.state_dict()
        grown = dict(state)
        for s in range(len(self.nets)):
            key = f"nets.{s}.inp.0.weight"
            w, target = state.get(key), own[key]
            if self.config.image_guidance and w is not None and w.shape[1] == target.shape[1] - IMAGE_CHANNELS:
                grown[key] = torch.cat([w, w.new_zeros(w.shape[0], IMAGE_CHANNELS, *w.shape[2:])], 1)
        self.load_state_dict(grown)

    @classmethod
    def paper(cls, **overrides) -> "PointFusion":
        """The paper's architecture (:meth:`PointFusionConfig.paper`)."""
        return cls(PointFusionConfig.paper(**overrides))

    @property
    def uses_fill(self) -> bool:
        return self.config.prior == "fill"

    @property
    def stride(self) -> int:
        return 2 ** (self.config.num_fusion_nets - 1)

    def forward(self, rgb: Tensor, points: Tensor, intrinsics: Tensor, *, lengths: Optional[Tensor] = None) -> dict:
        B, _, H, W = rgb.shape
        if intrinsics.dim() == 2:
            intrinsics = intrinsics.expand(B, 3, 3)
        pts, lengths, unit = self._prepare_points(points, intrinsics, (H, W), lengths)
        # pad to the network stride (bottom/right, so the intrinsics are unchanged)
        st = self.stride
        Hp, Wp = math.ceil(H / st) * st, math.ceil(W / st) * st
        rgb_p = F.pad(rgb, (0, Wp - W, 0, Hp - H), mode="replicate")
        sizes = [(Hp // 2**s, Wp // 2**s) for s in range(self.config.num_fusion_nets)]
        u = unit.view(B, 1)

        # per-scale projections of the (compacted, valid) points; the fill model's guidance per scale
        projs = []
        tie_break = intrinsics.new_zeros(3, 3)
        tie_break[0, 2], tie_break[1, 2] = TIE_BREAK_PX
        for s, size in enumerate(sizes):
            K_s = ops.scale_intrinsics(intrinsics, (Hp, Wp), size, mode="stride") if s else intrinsics
            projs.append(ops.project_points(pts, K_s + tie_break, size, lengths=lengths))
        if self.uses_fill:
            guides, logfill = zip(*(self._guidance(p, size, lengths, u) for p, size in zip(projs, sizes)))
            sparse_in = guides[0]
        else:
            guides, logfill = [None] * len(sizes), [None] * len(sizes)
            sparse, mask = ops.sparse_depth(projs[0].pix, projs[0].depth / u, (Hp, Wp))
            sparse_in = torch.cat([sparse, mask.to(sparse.dtype)], 1)

        # the 3D branch: at most max_points_3d points, centred and in the unit sphere per sample; one kNN
        sub, sub_lengths = self._subset_3d(lengths, pts.shape[1])
        pts3 = pts if sub is None else torch.gather(pts, 1, sub.unsqueeze(-1).expand(-1, -1, 3))
        pos, idx = self._point_geometry(pts3, sub_lengths)
        # beyond the cap every point takes the 3D features of its nearest subset point (a subset point its own):
        # scattered from the subset alone, most pixels with a point would lack the 3D features they always had in
        # training, which cost 14% RMSE at 20k points at 640 px on TUM fr1/rpy (docs/results.md, session 9)
        spread = None if sub is None else ops.knn(pts, pts3, 1, queries_lengths=lengths,
                                                   points_lengths=sub_lengths).idx[..., 0].clamp_min(0)
        logz = torch.log((pts3[..., 2] / u).clamp_min(1e-6)) if self.config.point_depth_feature else None

        if self.stem_rgbd[0][0].weight.is_contiguous(memory_format=torch.channels_last):  # see cat_channels
            rgb_p = rgb_p.contiguous(memory_format=torch.channels_last)
        x = cat_channels([self.stem_sparse(sparse_in), self.stem_rgbd(cat_channels([rgb_p, sparse_in]))])
        feats = []
        for layer in self.pyramid:
            x = layer(x)
            feats.append(x)
        multiscale, conf = [None] * len(sizes), None
        prev_f = prev_logd = None
        for s in reversed(range(len(sizes))):
            inp = [feats[s]]
            if prev_f is not None:
                prev_f = upsample_stride(prev_f, sizes[s])
                prev_logd = upsample_stride(prev_logd, sizes[s])
                inp += [prev_f, prev_logd]
                prev_f_proj = self.feat_proj[s](prev_f)
            else:
                prev_f_proj = None
            if self.uses_fill and self.config.guidance:
                inp.append(guides[s].to(feats[s].dtype))
            if self.config.image_guidance:  # last, so that its input weights are the ones a grown load zeroes
                inp.append((F.avg_pool2d(rgb_p, 2**s) if s else rgb_p).to(feats[s].dtype))
            # logd is log(depth / unit) for the paper's network, the residual on log(fill / unit) for the fill model
            f, logd, c = self.nets[s](cat_channels(inp), prev_f_proj, prev_logd,
                                      projs[s].pix if pts.shape[1] else None, pos, idx, sub_lengths, logz, sub, spread)
            out = logd if logfill[s] is None else logfill[s] + logd.float()
            out = out.clamp(-self.config.max_log_depth, self.config.max_log_depth)
            multiscale[s] = torch.exp(out.float()) * unit.view(B, 1, 1, 1)
            prev_f, prev_logd = f, (out if logfill[s] is None else logd)
            conf = c
        depth = multiscale[0][..., :H, :W]
        gate = conf[..., :H, :W].float() if conf is not None else torch.ones_like(depth)
        result = {"depth": depth, "gate": gate, "multiscale": multiscale, "unit": unit}
        if self.uses_fill:
            has = (lengths > 0).view(B, 1, 1, 1)
            result["fill"] = torch.where(has, torch.exp(logfill[0][..., :H, :W]) * unit.view(B, 1, 1, 1), 0.0)
        return result

    # ---- point handling ---------------------------------------------------------------------------------------
    def _guidance(self, proj, size, lengths: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """The fill model's inputs at one scale: ([B, 4, h, w] guidance, [B, 1, h, w] log(fill / unit)), float32.

        Without a point the fill is the unit (log 0) and the distance channel is that of the farthest pixel."""
        z = proj.depth.float() / u
        fill = ops.densify_uv(proj.uv.float(), z, size, lengths=lengths, sectors=self.config.fill_sectors)
        has = fill.distance.isfinite()
        logfill = torch.where(has, torch.log(fill.depth.clamp_min(1e-6)), 0.0)
        far = math.log1p(math.hypot(*size))
        logdist = torch.where(has, torch.log1p(fill.distance.clamp(max=1e6)), far)
        sparse, mask = ops.sparse_depth(proj.pix, z, size)
        logsparse = torch.where(mask, torch.log(sparse.clamp_min(1e-6)), 0.0)
        return torch.cat([logfill, logsparse, mask.float(), logdist], 1), logfill

    def _subset_3d(self, lengths: Tensor, N: int):
        """Indices [B, M] of an evenly spread subset of each sample's valid points for the 3D branch, and its
        lengths; (None, lengths) when every point fits."""
        cap = self.config.max_points_3d
        if cap <= 0 or N <= cap:
            return None, lengths
        j = torch.arange(cap, device=lengths.device).view(1, cap)
        n = lengths.view(-1, 1)
        sub = torch.where(n > cap, (j * n) // cap, j).clamp(max=N - 1)     # stride n / cap through the valid points
        return sub, lengths.clamp(max=cap)

    def _prepare_points(self, points: Tensor, K: Tensor, size, lengths: Optional[Tensor]):
        """Projects at full resolution, compacts the points that land in the image to the front (fixed N), and
        computes the depth unit (median valid depth, 1 without points). Exact copies of an earlier point are
        dropped: a point given twice carries no more information, and it would change the 3D branch's
        neighbourhoods."""
        B, N = points.shape[:2]
        points = points.float()
        if N == 0:
            return points, torch.zeros(B, dtype=torch.long, device=points.device), points.new_ones(B)
        proj = ops.project_points(points, K.float(), size, lengths=lengths)
        valid = (proj.pix >= 0) & ~_repeats(points)                             # [B, N]
        order = torch.sort((~valid).to(torch.int8), dim=1, stable=True).indices
        pts = torch.gather(points, 1, order.unsqueeze(-1).expand(B, N, 3))
        n_valid = valid.sum(1)
        keep = torch.arange(N, device=points.device).view(1, N) < n_valid.view(B, 1)
        pts = torch.where(keep.unsqueeze(-1), pts, torch.zeros_like(pts))
        z = torch.where(keep, pts[..., 2], torch.full_like(pts[..., 2], float("nan")))
        unit = torch.nanmedian(z, dim=1).values
        unit = torch.where(n_valid > 0, unit, torch.ones_like(unit))
        return pts, n_valid, unit

    def _point_geometry(self, pts: Tensor, lengths: Tensor):
        B, N = pts.shape[:2]
        if N == 0:
            return pts.transpose(1, 2), None
        keep = (torch.arange(N, device=pts.device).view(1, N) < lengths.view(B, 1)).unsqueeze(-1)
        cnt = lengths.clamp_min(1).view(B, 1, 1).to(pts.dtype)
        centre = (pts * keep).sum(1, keepdim=True) / cnt
        rel = torch.where(keep, pts - centre, torch.zeros_like(pts))
        radius = rel.norm(dim=-1).amax(1).clamp_min(1e-6).view(B, 1, 1)
        pos = rel / radius                                                      # [B, N, 3] in the unit sphere
        idx = ops.knn(pos, pos, self.config.neighbors, queries_lengths=lengths, points_lengths=lengths).idx
        return pos.transpose(1, 2).contiguous(), idx
