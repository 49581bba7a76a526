"""The packed scene that scene layout writes and ray casting and shading read: one row per slot (a primitive).

A scene is a few fixed-width float64 tensors per image (stacked to [B, ...] and moved to the rendering device for
a batch):

- ``geo`` [P, G]: one row per slot: type, centre (3), half-size (3), yaw, normal (3) (planes only), active.
  The environment comes first (indoor: the six room faces, slot ``2a + (d_a > 0)`` is the face hit by rays going
  - / + along axis a; outdoor: ground plane and far background wall), then boxes, cylinders and spheres, each
  type padded with inactive slots to its maximum count, so every image of a batch has the same P.
- ``mats`` [P, M]: pattern, colour A (3), colour B (3), frequency, angle, specular, shininess, noise amplitude,
  photo selector in [0, 1).
- ``lights`` [4, 8]: type (0 off, 1 point, 2 directional), position or direction (3), rgb intensity (3), range.
- ``ambient`` [3], ``sky`` [6] (top and bottom colour), ``cam`` [3], ``R`` [3, 3], ``K`` [3, 3], ``look`` [LOOK
  columns] (camera and sensor parameters, see :mod:`.sensor`).

World frame: x, z horizontal, y up, floor/ground at y = 0, metres.
"""
from __future__ import annotations

import torch
from torch import Tensor

INF = float("inf")
EPS = 1e-4  # smallest ray parameter that counts as a hit (rays never hit the surface they start on)
# geometry types of a slot
PLANE, BOX, CYL, SPHERE, INNER_CYL = 0, 1, 2, 3, 4
# texture patterns
N_PATTERNS = 7  # plain, checker, stripes, noise, gradient, marble, tiles; then PHOTO
PHOTO = 7  # a photo texture (when the scenes have photos; value noise otherwise)
G = 12  # columns of a geometry row
M = 13  # columns of a material row


def geo_row(kind: int, centre, half, yaw=0.0, normal=(0.0, 0.0, 0.0), active=1.0) -> Tensor:
    """One geometry row, float64 [G]."""
    row = torch.zeros(G, dtype=torch.float64)
    row[0] = kind
    row[1:4] = torch.as_tensor(centre, dtype=torch.float64).reshape(3)
    row[4:7] = torch.as_tensor(half, dtype=torch.float64).reshape(3)
    row[7] = float(yaw)
    row[8:11] = torch.as_tensor(normal, dtype=torch.float64)
    row[11] = float(active)
    return row
