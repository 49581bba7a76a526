"""Drop-in ``torch.nn`` modules built on ``pointfusion.ops``."""
from .knn import KNN
from .fkaconv import FKAConv

__all__ = ["KNN", "FKAConv"]
