"""Training: the paper's recipe on the synthetic scenes, exact resume, torchrun + DDP (``pointfusion train``)."""
from ..models import ModelConfig, build_model
from .config import (CheckpointConfig, DataConfig, LossConfig, OptimConfig, TrainConfig, apply_overrides,
                     config_from_dict, config_to_dict, load_config)
from .data import StreamBatchSampler, SyntheticFrames, SyntheticTrainingStream, collate_training_batch, draw_points
from .distributed import DistInfo
from .schedules import CosineLR, PaperLRDecay, paper_lr
from .trainer import Trainer

__all__ = ["TrainConfig", "ModelConfig", "DataConfig", "OptimConfig", "LossConfig", "CheckpointConfig", "load_config",
           "apply_overrides", "config_from_dict", "config_to_dict", "Trainer", "PaperLRDecay", "paper_lr",
           "build_model", "CosineLR", "DistInfo", "SyntheticTrainingStream", "SyntheticFrames", "StreamBatchSampler",
           "collate_training_batch", "draw_points"]
