"""Building a network from the ``model`` section of a training config, and the config a checkpoint records."""
from __future__ import annotations

import dataclasses
import json
from typing import Any, Dict, Mapping, Union

from torch import nn

from .config import ModelConfig
from .pointfusion import PointFusion

__all__ = ["build_model", "model_config_dict"]


def build_model(model_cfg: Union[ModelConfig, Mapping[str, Any]]) -> nn.Module:
    """A :class:`PointFusion` from a training config's ``model`` section (:meth:`ModelConfig.architecture`).

    Args:
        model_cfg: a :class:`ModelConfig`, or a dict of its fields (``{"width": 0.25}``, ``{"preset": "paper"}``).
            Without a preset and without ``prior`` it is the default (fill) model; ``preset="paper"`` gives the
            paper's network, the other fields overriding.

    Raises:
        ValueError: an unknown preset or field.
    """
    if not isinstance(model_cfg, ModelConfig):
        names = {f.name for f in dataclasses.fields(ModelConfig)}
        unknown = sorted(set(model_cfg) - names)
        if unknown:
            raise ValueError(f"build_model: unknown model field(s) {unknown}; valid: {sorted(names)}")
        model_cfg = ModelConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in model_cfg.items()})
    return PointFusion(model_cfg.architecture())


def model_config_dict(model: nn.Module, fallback: Mapping[str, Any]) -> Dict[str, Any]:
    """The config a checkpoint records for ``model``, as JSON types: ``model.config`` when it is a dataclass
    (:class:`PointFusionConfig` for a PointFusion), else ``fallback``."""
    cfg = getattr(model, "config", None)
    d = dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(fallback)
    return json.loads(json.dumps(d))
