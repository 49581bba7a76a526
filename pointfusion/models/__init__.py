"""Depth models built on pointfusion's ops."""
from .pointfusion import PointFusion, PointFusionConfig

__all__ = ["PointFusion", "PointFusionConfig"]
