"""Drop-in ``torch.nn`` modules built on ``pointfusion.ops``."""
from .fkaconv import FKAConv
from .knn import KNN
from .projection import ProjectPoints, SparseDepth
from .scatter import GatherFromImage, ScatterToImage

__all__ = ["KNN", "FKAConv", "ProjectPoints", "SparseDepth", "ScatterToImage", "GatherFromImage"]
