"""Pure-PyTorch references of every pointfusion op: the readable specification and the test oracle.

They favour clarity over speed and memory (e.g. ``knn`` materialises all B x M x N distances) and are kept apart
from the product: ``pointfusion.ops`` never calls them, except through the opt-in fallback
(``pointfusion.set_use_reference(True)`` or ``POINTFUSION_USE_REFERENCE=1``, with a warning; see
:func:`pointfusion.ops._common.reference_fallback`). ``pointfusion.ops.sample_support`` has its own
implementation; the one here is its oracle.

Modules, one per op family:

* :mod:`.knn` -- ``knn``
* :mod:`.projection` -- ``project_points``, ``sparse_depth``
* :mod:`.scatter` -- ``scatter_to_image``, ``gather_from_image``
* :mod:`.densify` -- ``densify`` (of ``densify_uv``)
* :mod:`.fkaconv` -- ``fkaconv``, the masked variable-length FKAConv
* :mod:`.sampling` -- ``sample_support``
* :mod:`.lightconvpoint` -- ``LCPFKAConv``, ``lcp_gather``, ``lcp_weights``: LightConvPoint's FKAConv, the
  weight-compatibility oracle

Every name is re-exported here: ``pointfusion.reference.knn(...)``.
"""
from .densify import densify
from .fkaconv import fkaconv
from .knn import knn
from .lightconvpoint import LCPFKAConv, lcp_gather, lcp_weights
from .projection import project_points, sparse_depth
from .sampling import sample_support
from .scatter import gather_from_image, scatter_to_image

__all__ = ["knn", "fkaconv", "sample_support", "LCPFKAConv", "lcp_gather", "lcp_weights",
           "project_points", "sparse_depth", "scatter_to_image", "gather_from_image", "densify"]
