"""Drop-in ``torch.nn`` modules built on ``pointfusion.ops``."""
from .knn import KNN
from .projection import ProjectPoints, SparseDepth
from .scatter import GatherFromImage, ScatterToImage

__all__ = ["KNN"]
__all__ += ["ProjectPoints", "SparseDepth", "ScatterToImage", "GatherFromImage"]
