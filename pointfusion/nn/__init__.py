"""Drop-in ``torch.nn`` modules built on ``pointfusion.ops``."""
from .knn import KNN

__all__ = ["KNN"]
