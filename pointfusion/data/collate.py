"""Batching samples whose point clouds differ in size: padded [B, N, 3] points + ``lengths``
(docs/data.md#conventions)."""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import torch
from torch import Tensor

__all__ = ["pad_points", "collate"]


def pad_points(clouds: Sequence[Tensor], n: Optional[int] = None) -> Tuple[Tensor, Tensor]:
    """Stack point clouds of different sizes into a zero-padded batch.

    Args:
        clouds: B tensors [N_i, 3] (same dtype and device).
        n: padded width (default the largest N_i); clouds longer than ``n`` are an error, not cut silently.

    Returns:
        ``(points [B, n, 3], lengths int64 [B])``.
    """
    if not clouds:
        raise ValueError("pad_points: need at least one cloud")
    sizes = [int(c.shape[0]) for c in clouds]
    for i, c in enumerate(clouds):
        if c.dim() != 2 or c.shape[1] != 3:
            raise ValueError(f"pad_points: cloud {i} must be [N, 3], got {list(c.shape)}")
    width = max(sizes) if n is None else int(n)
    if max(sizes) > width:
        raise ValueError(f"pad_points: a cloud has {max(sizes)} points, more than n = {width}")
    out = clouds[0].new_zeros(len(clouds), width, 3)
    for i, c in enumerate(clouds):
        out[i, :sizes[i]] = c
    return out, torch.tensor(sizes, dtype=torch.int64, device=out.device)


def collate(samples: List[Dict[str, object]]) -> Dict[str, object]:
    """A ``DataLoader`` ``collate_fn`` for the sample dicts of ``pointfusion.data``.

    Tensors of equal shapes are stacked; ``points`` ([N_i, 3] each) become padded [B, Nmax, 3] with ``lengths``
    [B]; other values (names, ...) become lists.

    Raises:
        ValueError: samples with different keys, or tensors of different shapes under one key (images of
            different sizes need a cropping collate).
    """
    if not samples:
        raise ValueError("collate: empty batch")
    keys = set(samples[0])
    for i, s in enumerate(samples):
        if set(s) != keys:
            raise ValueError(f"collate: sample {i} has keys {sorted(s)}, sample 0 has {sorted(keys)}")
    out: Dict[str, object] = {}
    for k in samples[0]:
        vals = [s[k] for s in samples]
        if k == "points":
            out["points"], out["lengths"] = pad_points(vals)
        elif isinstance(vals[0], Tensor):
            shapes = {tuple(v.shape) for v in vals}
            if len(shapes) > 1:
                raise ValueError(f"collate: '{k}' has different shapes in one batch: {sorted(shapes)}")
            out[k] = torch.stack(vals)
        else:
            out[k] = vals
    return out
