"""Training and validation samples from the synthetic scenes, addressed by index so runs resume exactly.

The training stream is infinite: sample ``g`` (g = 0, 1, 2, ...) is a pure function of the run seed and ``g``:
which scene (a new one per sample, or a reshuffled pass over ``train_scenes`` scenes), indoor or outdoor, the
augmentation, the number of points and their pattern. A run that knows the next ``g`` therefore continues exactly,
with any number of DataLoader workers, and distributed ranks take disjoint, strided shares of each global batch
(:class:`StreamBatchSampler`, the DistributedSampler equivalent for a stream).

Point counts: 0 with probability ``zero_points_fraction``, otherwise log-uniform in ``[max(points_min, 1),
points_max]`` (so 2-32 points are about as common as 100-1000), or with probability ``points_focus_fraction``
log-uniform in ``points_focus``; the pattern is drawn by the ``patterns`` weights.
Points are sampled from the (augmented) sensor-like depth, which is also the supervision (0 = hole, masked).
"""
from __future__ import annotations

import math
from typing import Dict, Iterator, List, Optional, Sequence

import torch
from torch import Tensor

from ..data import mix_seed  # noqa: F401  (re-exported: the stream's seeds)
from ..data.collate import pad_points
from ..data.points import PATTERNS as PATTERN_NAMES, draw_points  # noqa: F401  (re-exported: the stream's draws)
from .config import DataConfig

__all__ = ["mix_seed", "SyntheticTrainingStream", "SyntheticFrames", "StreamBatchSampler", "collate_training_batch",
           "draw_points", "PATTERN_NAMES"]

def _generator(*values: int) -> torch.Generator:
    return torch.Generator().manual_seed(mix_seed(*values))


class _Scenes:
    """Lazily built renderers per kind (each worker process builds its own)."""

    def __init__(self, cfg: DataConfig, device):
        self.cfg, self.device, self._by_kind = cfg, torch.device(device), {}

    def kind_of(self, scene: int, salt: int) -> str:
        if self.cfg.kind != "mixed":
            return self.cfg.kind
        u = mix_seed(salt, scene, 0x6B1D) / float(1 << 63)
        return "outdoor" if u < self.cfg.outdoor_fraction else "indoor"

    def render(self, kind: str, seeds: Sequence[int]) -> Dict[str, Tensor]:
        from ..data import SyntheticScenes

        if kind not in self._by_kind:
            self._by_kind[kind] = SyntheticScenes(kind, tuple(self.cfg.image_size), device=self.device,
                                                  shadows=self.cfg.shadows, doorways=self.cfg.doorways)
        return self._by_kind[kind].render(list(seeds))

    def render_items(self, scenes: Sequence[int], split: str, salt: int) -> List[Dict[str, Tensor]]:
        """One dict per scene index (``rgb``, ``depth``, ``intrinsics``), rendered in one call per kind."""
        from ..data import SPLIT_SEED_BASE

        out: List[Optional[Dict[str, Tensor]]] = [None] * len(scenes)
        kinds = [self.kind_of(s, salt) for s in scenes]
        for kind in sorted(set(kinds)):
            pos = [i for i, k in enumerate(kinds) if k == kind]
            r = self.render(kind, [SPLIT_SEED_BASE[split] + scenes[i] for i in pos])
            for j, i in enumerate(pos):
                out[i] = {"rgb": r["rgb"][j], "depth": r["depth"][j], "intrinsics": r["intrinsics"][j]}
        return out  # type: ignore[return-value]


class SyntheticTrainingStream(torch.utils.data.Dataset):
    """The infinite, index-addressed training stream (see the module docstring).

    Args:
        cfg: the data settings.
        seed: the run seed.
        device: where to render and sample (``"cpu"`` in DataLoader workers, or the training device).

    Items (``stream[g]`` or, faster, ``stream.__getitems__([g0, g1, ...])``, which renders a batch in one call
    per scene kind): dicts with ``rgb`` [3, H, W] float32 in [0, 1], ``depth`` [1, H, W] float32 metres (0 =
    invalid), ``intrinsics`` [3, 3] float32, ``points`` [N, 3] float32 camera frame, ``index`` (g).
    """

    def __init__(self, cfg: DataConfig, *, seed: int = 0, device="cpu"):
        unknown = sorted(set(cfg.patterns) - set(PATTERN_NAMES))
        if unknown:
            raise ValueError(f"data.patterns: unknown pattern(s) {unknown}; known: {list(PATTERN_NAMES)}")
        self.cfg, self.seed = cfg, int(seed)
        self.scenes = _Scenes(cfg, device)
        self._augment = None
        self._perm_epoch, self._perm = -1, None
        names = [p for p in PATTERN_NAMES if cfg.patterns.get(p, 0) > 0]
        self._pattern_names = names
        self._pattern_weights = torch.tensor([float(cfg.patterns[p]) for p in names], dtype=torch.float64)

    def __len__(self) -> int:  # the stream is endless; DataLoader only needs this for its own bookkeeping
        return 1 << 62

    def scene_index(self, g: int) -> int:
        """The training scene of stream sample ``g``."""
        T = self.cfg.train_scenes
        if T == 0:
            return g
        epoch = g // T
        if epoch != self._perm_epoch:
            self._perm = torch.randperm(T, generator=_generator(self.seed, epoch, 0x5CE7E))
            self._perm_epoch = epoch
        return int(self._perm[g % T])

    def point_spec(self, g: int, generator: torch.Generator) -> tuple:
        """(count, pattern) of sample ``g``, drawn from its generator."""
        c = self.cfg
        u = float(torch.rand(1, generator=generator, dtype=torch.float64))
        lo, hi = max(c.points_min, 1), c.points_max
        if (c.points_min == 0 and u < c.zero_points_fraction) or hi == 0:
            n = 0
        else:
            v = float(torch.rand(1, generator=generator, dtype=torch.float64))
            if c.points_focus_fraction > 0:  # (drawn only then, so that older configs keep their stream)
                f = float(torch.rand(1, generator=generator, dtype=torch.float64))
                if f < c.points_focus_fraction:
                    lo, hi = c.points_focus
            n = min(hi, int(math.exp(math.log(lo) + v * (math.log(hi + 1) - math.log(lo)))))
        k = int(torch.multinomial(self._pattern_weights, 1, generator=generator))
        return n, self._pattern_names[k]

    def __getitem__(self, g: int) -> Dict[str, Tensor]:
        return self.__getitems__([g])[0]

    def __getitems__(self, indices: Sequence[int]) -> List[Dict[str, Tensor]]:
        indices = [int(g) for g in indices]
        items = self.scenes.render_items([self.scene_index(g) for g in indices], "train", self.seed)
        out = []
        for g, item in zip(indices, items):
            gen = _generator(self.seed, g, 0x7A1)
            if self.cfg.augment:
                item = self._augmentation()(item, gen)
            n, pattern = self.point_spec(g, gen)
            item["points"] = draw_points(pattern, item, n, gen).float()
            item["index"] = g
            out.append(item)
        return out

    def _augmentation(self):
        if self._augment is None:
            from ..data import Augmentation
            self._augment = Augmentation()
        return self._augment


class SyntheticFrames(torch.utils.data.Dataset):
    """A fixed set of synthetic frames of the ``val`` or ``test`` split (seeds never used in training).

    Args:
        cfg: the data settings (kind, outdoor_fraction, image_size, shadows).
        split: ``"val"`` or ``"test"``.
        num: number of frames (scene indices 0 .. num - 1 of the split).
        device: where to render.

    Items: dicts with ``rgb``, ``depth``, ``intrinsics`` as :class:`SyntheticTrainingStream`'s, plus ``name``
    (``"<split>/<index>"``). Rendered frames are cached (a validation set is rendered once per run).
    """

    def __init__(self, cfg: DataConfig, *, split: str, num: int, device="cpu"):
        if split not in ("val", "test"):
            raise ValueError(f"SyntheticFrames: split must be 'val' or 'test', got {split!r}")
        self.cfg, self.split, self.num = cfg, split, int(num)
        self.scenes = _Scenes(cfg, device)
        self._cache: Dict[int, Dict[str, Tensor]] = {}

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, i: int) -> Dict[str, object]:
        if not 0 <= i < self.num:
            raise IndexError(f"SyntheticFrames: index {i} out of range [0, {self.num})")
        if i not in self._cache:
            todo = list(range(i, min(i + 16, self.num)))  # render a few at once
            todo = [j for j in todo if j not in self._cache]
            # The kind salt is fixed (not the run seed): a split's frames are the same in every run.
            for j, item in zip(todo, self.scenes.render_items(todo, self.split, 0)):
                self._cache[j] = item
        return dict(self._cache[i], name=f"{self.split}/{i}")


class StreamBatchSampler(torch.utils.data.Sampler):
    """Yields this rank's share of consecutive global batches of the stream, from sample ``start`` on.

    Global batch t covers stream indices ``[start + t G, start + (t + 1) G)`` with ``G = batch_size x
    world_size``; rank r takes ``start + t G + r + j world_size`` for ``j < batch_size`` (strided, as
    DistributedSampler). Endless.
    """

    def __init__(self, start: int, batch_size: int, rank: int = 0, world_size: int = 1):
        self.start, self.batch_size, self.rank, self.world = int(start), int(batch_size), int(rank), int(world_size)

    def __iter__(self) -> Iterator[List[int]]:
        G = self.batch_size * self.world
        p = self.start
        while True:
            yield [p + self.rank + j * self.world for j in range(self.batch_size)]
            p += G


def collate_training_batch(items: Sequence[Dict[str, Tensor]]) -> Dict[str, Tensor]:
    """Stacks training or validation samples of one image size and pads their points (the trainer's
    ``collate_fn``; :func:`pointfusion.data.collate` is the general one, for any keys).

    Returns:
        dict with ``rgb`` [B, 3, H, W], ``depth`` [B, 1, H, W], ``intrinsics`` [B, 3, 3], ``points`` [B, N, 3]
        (zeros after each cloud) and ``lengths`` int64 [B]. N is at least 1, so that every parameter of the 3D
        branch takes part in every step (DDP needs the same parameters used on every rank), even when no
        sample of the batch has a point.
    """
    n = max(max(int(it["points"].shape[0]) for it in items), 1)
    pts, lengths = pad_points([it["points"] for it in items], n)
    return {"rgb": torch.stack([it["rgb"] for it in items]), "depth": torch.stack([it["depth"] for it in items]),
            "intrinsics": torch.stack([it["intrinsics"] for it in items]), "points": pts, "lengths": lengths}
