"""Model configurations (torch-free): :class:`PointFusionConfig`, the architecture, and :class:`ModelConfig`, the
``model`` section of a training config (:func:`pointfusion.models.build_model` turns it into a network)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple

__all__ = ["PointFusionConfig", "ModelConfig"]


@dataclass
class PointFusionConfig:
    """Architecture settings.

    Attributes:
        channels: 2D feature channels per scale, finest first (one entry per Fusion-Net).
        point_channels: hidden channels of the 3D branch per scale (FKAConv C -> P -> C).
        width: multiplier on every channel count (0.25 gives a small CPU model).
        num_fusion_nets: 2-6 (the paper's ablation); channel lists are cut or extended.
        use_3d_branch / use_confidence: ablation switches.
        neighbors: K of the FKAConv neighbourhoods; kernel_size: S of FKAConv.
        max_log_depth: clamp of the predicted log(depth / unit) for numerical safety.
        prior: ``"fill"``: every scale predicts log(depth) as log(fill) + a residual whose last layers start at
            zero (an untrained model *is* the dense fill of :func:`pointfusion.ops.densify_uv`); ``"none"``: the
            paper's network, which predicts log(depth / unit) directly.
        guidance: feed [log fill, log sparse depth, mask, log(1 + distance to the nearest point)] of each scale
            to every Fusion-Net, not only to the stem (only with ``prior="fill"``).
        point_depth_feature: give the 3D branch each point's own log(depth / unit) as an extra input channel.
        fill_sectors: ``sectors`` of the dense fill (1, 4 or 8).
        max_points_3d: the 3D branch (kNN + FKAConv) runs on at most this many points per sample, an evenly
            spread subset of the valid ones (the fill and the sparse maps always use every point), so that a full
            LiDAR scan or an AR depth map costs what a few thousand points cost. 0: no limit.
        image_guidance: also feed the image, area-averaged to each scale, to every Fusion-Net (3 input channels,
            appended last; their weights start at zero, so a checkpoint without them loads unchanged, see
            :meth:`PointFusion.load_grown_state_dict`).
    """

    channels: Tuple[int, ...] = (32, 64, 128, 160, 192)
    point_channels: Tuple[int, ...] = (16, 32, 44, 60, 88)
    stem_channels: int = 32
    width: float = 1.0
    num_fusion_nets: int = 5
    use_3d_branch: bool = True
    use_confidence: bool = True
    neighbors: int = 16
    kernel_size: int = 16
    max_log_depth: float = 8.0
    prior: str = "fill"
    guidance: bool = True
    point_depth_feature: bool = True
    fill_sectors: int = 4
    max_points_3d: int = 4096
    image_guidance: bool = False

    # Fields added with the fill model, and the values that give the paper's network: a saved config without
    # ``prior`` was written before they existed.
    PAPER = {"prior": "none", "guidance": False, "point_depth_feature": False, "max_points_3d": 0}
    # Fields that older saved configs list and that no longer exist (ignored on load): ``extra`` was never used.
    RETIRED = ("extra",)

    @classmethod
    def paper(cls, **overrides) -> "PointFusionConfig":
        """The paper's architecture (Huynh et al. 2021): direct log-depth prediction, sparse depth into the
        stem only."""
        return cls(**{**cls.PAPER, **overrides})

    @classmethod
    def unknown_fields(cls, d: dict) -> list:
        """The keys of a saved config that are neither fields nor :attr:`RETIRED`, sorted."""
        return sorted(set(d) - {f.name for f in dataclasses.fields(cls)} - set(cls.RETIRED))

    @classmethod
    def from_dict(cls, d: dict) -> "PointFusionConfig":
        """A config from saved fields (lists become tuples); a dict from before the fill model gets the paper's
        architecture; retired fields (:attr:`RETIRED`) are dropped. Unknown keys raise ValueError."""
        d = {k: v for k, v in d.items() if k not in cls.RETIRED}
        unknown = cls.unknown_fields(d)
        if unknown:
            raise ValueError(f"PointFusionConfig: unknown field(s) {unknown}; "
                             f"valid: {sorted(f.name for f in dataclasses.fields(cls))}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        if "prior" not in kw:
            kw = {**cls.PAPER, **kw}
        return cls(**kw)

    def scaled(self, values) -> list[int]:
        vals = list(values)
        while len(vals) < self.num_fusion_nets:  # extend geometrically for a 6th scale
            vals.append(vals[-1] + (vals[-1] - vals[-2]))
        return [max(4, int(round(v * self.width))) for v in vals[: self.num_fusion_nets]]


@dataclass
class ModelConfig:
    """The ``model`` section of a training config: which network :func:`pointfusion.models.build_model` builds.

    Every field but ``preset`` is the :class:`PointFusionConfig` field of that name; ``None`` means "not given" (it
    is left out of the saved ``config.json``, which stays the section as written, e.g. ``{"width": 0.25}``).

    Attributes:
        preset: ``"paper"`` (the paper's network, :data:`PointFusionConfig.PAPER`, the given fields overriding),
            ``"default"`` or None (the default fill-refining model, the given fields overriding).
    """

    preset: Optional[str] = None
    channels: Optional[Tuple[int, ...]] = None
    point_channels: Optional[Tuple[int, ...]] = None
    stem_channels: Optional[int] = None
    width: Optional[float] = None
    num_fusion_nets: Optional[int] = None
    use_3d_branch: Optional[bool] = None
    use_confidence: Optional[bool] = None
    neighbors: Optional[int] = None
    kernel_size: Optional[int] = None
    max_log_depth: Optional[float] = None
    prior: Optional[str] = None
    guidance: Optional[bool] = None
    point_depth_feature: Optional[bool] = None
    fill_sectors: Optional[int] = None
    max_points_3d: Optional[int] = None
    image_guidance: Optional[bool] = None

    def to_dict(self) -> Dict[str, Any]:
        """The given fields only (``preset`` included), as JSON types."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
                if v is not None}

    def architecture(self) -> PointFusionConfig:
        """The :class:`PointFusionConfig` this section asks for.

        Raises:
            ValueError: an unknown ``preset``.
        """
        d = self.to_dict()
        preset = d.pop("preset", None)
        if preset not in (None, "paper", "default"):
            raise ValueError(f"model.preset must be 'paper' or 'default', got {preset!r}")
        if preset == "paper":
            d = {**PointFusionConfig.PAPER, **d}
        elif "prior" not in d:
            d["prior"] = PointFusionConfig.prior  # a new run without a preset: the default (fill) model
        return PointFusionConfig.from_dict(d)

