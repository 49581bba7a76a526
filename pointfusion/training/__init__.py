"""Training: the paper's recipe on the synthetic scenes, exact resume, torchrun + DDP (``pointfusion train``)."""
from .config import (CheckpointConfig, DataConfig, LossConfig, OptimConfig, TrainConfig, apply_overrides,
                     config_from_dict, config_to_dict, load_config)
from .data import StreamBatchSampler, SyntheticFrames, SyntheticTrainingStream, collate, draw_points
from .trainer import CosineLR, DistInfo, PaperLRDecay, Trainer, build_model, paper_lr

__all__ = ["TrainConfig", "DataConfig", "OptimConfig", "LossConfig", "CheckpointConfig", "load_config",
           "apply_overrides", "config_from_dict", "config_to_dict", "Trainer", "PaperLRDecay", "paper_lr",
           "build_model", "CosineLR", "DistInfo", "SyntheticTrainingStream", "SyntheticFrames", "StreamBatchSampler", "collate",
           "draw_points"]
