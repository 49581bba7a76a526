"""Depth models built on pointfusion's ops: the network (:class:`PointFusion`), its architecture
(:class:`PointFusionConfig`), and :func:`build_model` from a training config's ``model`` section
(:class:`ModelConfig`)."""
from .build import build_model, model_config_dict
from .config import ModelConfig, PointFusionConfig
from .pointfusion import PointFusion

__all__ = ["PointFusion", "PointFusionConfig", "ModelConfig", "build_model", "model_config_dict"]
