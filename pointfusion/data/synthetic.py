"""Procedural synthetic RGB-D scenes with exact depth, by analytic ray casting in torch (the embedded default data).

Two kinds of scene:

- ``"indoor"``: a room (floor, four walls, ceiling) with boxes, cylinders and spheres as furniture, lit by 1-4
  point lights near the ceiling (plus an optional directional fill light) and an ambient term.
- ``"outdoor"``: a street: ground plane, buildings and two-box cars, poles, trees (trunk + crown), a far
  background wall around the camera and a sky (no depth), lit by a sun and a sky ambient. For LiDAR patterns.

Everything is randomised per image from its seed: room size, global scene scale, object count, placement, sizes
and materials (procedural textures: plain, checker, stripes, value noise, gradient, marble, tiles, optionally
photos; per-object colours; some surfaces shiny), lights, camera height, pitch, roll and yaw, intrinsics (field of
view, aspect, principal point), exposure, white balance, blur and image noise. Depth is the exact z of the first
hit, then a sensor model adds noise that grows with z and holes at depth edges, on dark, shiny and grazing surfaces
and beyond the range: ``depth`` is what an RGB-D sensor's ground truth looks like, ``depth_exact`` the analytic map.

Determinism: the scene of image i depends only on its seed (drawn on the CPU with ``torch.Generator``), so it is
the same on every device and in every batch composition; the per-pixel noise comes from a generator on the
rendering device seeded from the image seed, so it is reproducible per device (CPU and CUDA draw different noise).
The code path is the same on CPU and GPU (pure torch ops; ``device`` argument).

Speed (measured on the CPU): see :class:`SyntheticScenes`.

This module holds the public classes; :class:`SyntheticScenes` runs the renderer's parts in
:mod:`pointfusion.data.render`, in this order per call:

- :mod:`~pointfusion.data.render.scene_layout`: each seed -> its packed scene (geometry, materials, lights,
  camera, look), on the CPU; :mod:`~pointfusion.data.render.slots` is the packed scene's row layout;
- :mod:`~pointfusion.data.render.raycast`: camera rays, frustum culling, ray-primitive intersections, surface
  normals and texture coordinates, batched on the device;
- :mod:`~pointfusion.data.render.shading`: textures (procedural, or :mod:`~pointfusion.data.render.photos`), sky,
  direct light and shadows;
- :mod:`~pointfusion.data.render.sensor`: lens blur, image noise, and the depth sensor's noise and holes.

World frame used internally: x, z horizontal, y up, floor/ground at y = 0, metres. Outputs are in the camera
frame of docs/data.md#conventions (x right, y down, z forward; pixel centres at integer coordinates).
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from .render.photos import load_photos
from .render.raycast import camera_rays, first_hit, in_frustum, slot_groups, surface
from .render.scene_layout import sample_scene
from .render.sensor import LOOK_COLUMN, camera_effects, sensor_depth
from .render.shading import direct_light, sky, texture
from .render.slots import G, M

__all__ = ["SyntheticScenes", "SyntheticDataset", "SPLIT_SEED_BASE"]

# Seeds of image i in each split: base + i. The bases are far apart, so the splits never share a seed.
SPLIT_SEED_BASE = {"train": 0, "val": 1 << 40, "test": 2 << 40}


class SyntheticScenes:
    """Renders batches of random scenes with exact depth.

    Args:
        kind: ``"indoor"`` (rooms with furniture) or ``"outdoor"`` (street, for LiDAR patterns).
        image_size: (H, W) of every image of a render call.
        device: where to render (``"cpu"``, ``"cuda"``...); the code path is the same.
        shadows: cast shadows from the key (strongest) light; the other lights do not (each shadowing light
            costs a second pass of ray-object intersections).
        fov_range: horizontal field of view in degrees, drawn uniformly per image.
        scale_range: global scene scale (multiplies every length), drawn log-uniformly per image. The outdoor
            kind uses its square root, as streets vary less.
        sensor_noise: add depth noise (sigma = a z + b z^2, a and b random per image) and image noise.
        holes: make holes (depth 0) at depth edges, on dark, shiny and grazing surfaces, at random pixels and
            beyond a random maximum range.
        max_objects: (boxes, cylinders, spheres) slots per image; fewer are active in most images.
        photo_textures: False (procedural textures only), ``"auto"`` (also the photos that installed packages
            ship: matplotlib's sample data, scikit-image's ``skimage.data``), a folder of images, or a list of
            images (paths, uint8 [H, W, 3] arrays, float [3, H, W] tensors). About one surface in eight gets a
            photo (tinted by its colour); with no photos those surfaces get value noise. The scene geometry and
            all other materials are the same either way, but a seed's image depends on the photos available,
            hence the default off.
        doorways: probability that an indoor room opens through a doorway or a wide gap onto a space 1.5-6 m
            deeper (far depth behind a near edge, as real indoor frames have). 0 (the default) gives exactly the
            scenes of earlier versions; any value keeps every other draw of a seed the same.

    Speed at 228x304, batch 8, float32, torch 2.13 on the project's 2-core CPU machine, one torch thread, measured
    as CPU time per frame while other jobs shared the cores (``benchmarks/bench_data.py`` measures wall clock):
    indoor 0.16 s with shadows / 0.14 s without (about 6-7 frames/s per thread), outdoor 0.24 s / 0.13 s (about
    4 / 7.5 frames/s per thread); wall clock on the busy machine was 2.5-4.5 frames/s. Most of the time is the
    ray-object intersections (memory-bound elementwise passes); ``torch.compile`` of the box test alone made it
    10x faster in a trial, at 40 s of compile time, so it is not used by default. Not yet measured on a GPU.

    Example:
        >>> scenes = SyntheticScenes("indoor", (228, 304))
        >>> out = scenes.render([0, 1, 2, 3])       # four images, each fixed by its seed
        >>> out["rgb"].shape, out["depth"].shape, out["intrinsics"].shape
        (torch.Size([4, 3, 228, 304]), torch.Size([4, 1, 228, 304]), torch.Size([4, 3, 3]))
    """

    def __init__(self, kind: str = "indoor", image_size: Tuple[int, int] = (228, 304), *,
                 device: Union[str, torch.device] = "cpu", shadows: bool = True,
                 fov_range: Tuple[float, float] = (45.0, 85.0), scale_range: Tuple[float, float] = (0.6, 1.6),
                 sensor_noise: bool = True, holes: bool = True, max_objects: Optional[Tuple[int, int, int]] = None,
                 photo_textures=False, doorways: float = 0.0):
        if kind not in ("indoor", "outdoor"):
            raise ValueError(f"SyntheticScenes: kind must be 'indoor' or 'outdoor', got {kind!r}")
        H, W = (int(image_size[0]), int(image_size[1]))
        if H < 8 or W < 8:
            raise ValueError(f"SyntheticScenes: image_size must be at least (8, 8), got {tuple(image_size)}")
        if not (0 < fov_range[0] <= fov_range[1] < 170):
            raise ValueError(f"SyntheticScenes: fov_range must be within (0, 170) degrees, got {fov_range}")
        if not (0 < scale_range[0] <= scale_range[1]):
            raise ValueError(f"SyntheticScenes: scale_range must be positive and ordered, got {scale_range}")
        self.kind, self.image_size, self.device = kind, (H, W), torch.device(device)
        self.shadows, self.fov_range, self.scale_range = shadows, fov_range, scale_range
        if not 0.0 <= doorways <= 1.0:
            raise ValueError(f"SyntheticScenes: doorways must be a probability in [0, 1], got {doorways}")
        self.sensor_noise, self.holes, self.doorways = sensor_noise, holes, float(doorways)
        self.max_objects = tuple(max_objects) if max_objects is not None else (
            (8, 3, 3) if kind == "indoor" else (18, 6, 4))
        if len(self.max_objects) != 3 or min(self.max_objects) < 0:
            raise ValueError(f"SyntheticScenes: max_objects must be 3 counts >= 0, got {max_objects}")
        photos = load_photos(photo_textures)
        self.n_photos = len(photos)
        self._atlas = torch.cat(photos, -1).to(self.device) if photos else None

    # ---- public API -----------------------------------------------------------------------------------------
    def render(self, seeds: Union[int, Sequence[int], Tensor, None] = None, *,
               generator: Optional[torch.Generator] = None, batch: Optional[int] = None) -> Dict[str, Tensor]:
        """Render one image per seed.

        Args:
            seeds: an int, a sequence of ints or an int64 tensor [B]; image i is determined by ``seeds[i]`` alone.
            generator: instead of ``seeds``, draw ``batch`` seeds from this CPU generator.
            batch: number of images when ``generator`` is given.

        Returns:
            dict with

            - ``rgb`` [B, 3, H, W] float32 in [0, 1];
            - ``depth`` [B, 1, H, W] float32 metres, sensor-like (noise, holes), 0 = invalid;
            - ``depth_exact`` [B, 1, H, W] float32 exact z of the first hit, 0 where nothing is hit (sky);
            - ``valid`` [B, 1, H, W] bool, ``depth > 0``;
            - ``intrinsics`` [B, 3, 3] float32 (pixel centres at integer coordinates);
            - ``seed`` [B] int64.
        """
        seeds = self._seeds(seeds, generator, batch)
        scenes = [self._sample(int(s)) for s in seeds.tolist()]
        params = {k: torch.stack([s[k] for s in scenes]).to(self.device, torch.float32) for k in scenes[0]}
        out = self._render(params, seeds)
        out["seed"] = seeds.clone()
        return out

    # ---- seeds -----------------------------------------------------------------------------------------------
    @staticmethod
    def _seeds(seeds, generator, batch) -> Tensor:
        if seeds is None:
            if generator is None or batch is None:
                raise ValueError("SyntheticScenes.render: give seeds, or generator and batch")
            return torch.randint(0, 2 ** 62, (int(batch),), generator=generator, dtype=torch.int64)
        if generator is not None:
            raise ValueError("SyntheticScenes.render: give seeds or generator, not both")
        t = torch.as_tensor([seeds] if isinstance(seeds, int) else seeds, dtype=torch.int64).reshape(-1)
        if t.numel() == 0 or bool((t < 0).any()):
            raise ValueError(f"SyntheticScenes.render: seeds must be non-negative ints, at least one; got {seeds}")
        return t

    # ---- scene sampling (CPU, per image) ---------------------------------------------------------------------
    def _sample(self, seed: int) -> Dict[str, Tensor]:
        """The packed scene of one seed (float64 CPU tensors, see :func:`.scene_layout.sample_scene`)."""
        return sample_scene(seed, self.kind, self.image_size, self.fov_range, self.scale_range, self.max_objects,
                            self.doorways)

    # ---- rendering (device, batched) -------------------------------------------------------------------------
    CHUNK_RAYS = 65536  # rays per chunk on the CPU (all images of the batch together)
    SHADOW_LIGHTS = 1  # the key (strongest) light casts shadows, the others do not: each costs a full ray pass

    def _render(self, p: Dict[str, Tensor], seeds: Tensor) -> Dict[str, Tensor]:
        """Render the stacked scenes ``p`` (float32 [B, ...] on the device) of ``seeds`` [B]; see :meth:`render`."""
        H, W = self.image_size
        dev = self.device
        B = p["K"].shape[0]
        K, R, cam, geo = p["K"], p["R"], p["cam"], p["geo"]
        d = camera_rays(K, R, self.image_size)
        active = geo[..., 11] > 0
        n_env = 6 if self.kind == "indoor" else 2
        cam_groups = slot_groups(geo, active & in_frustum(geo, cam, R, K, self.image_size), n_env, self.max_objects)
        shadow_groups = slot_groups(geo, active, n_env, self.max_objects) if self.shadows else None
        # Rays go through in chunks: the [B, objects, rays] temporaries then stay in the CPU caches, which is
        # several times faster than whole-image passes (on a GPU, one chunk is the whole image).
        step = H * W if dev.type != "cpu" else max(1, self.CHUNK_RAYS // max(B, 1))
        parts = [self._trace(cam[:, None, :], d[:, i:i + step], p, cam_groups, shadow_groups, seeds)
                 for i in range(0, H * W, step)]
        t, albedo, radiance, spec, normal = (torch.cat(x, 1) for x in zip(*parts))
        hit = torch.isfinite(t)

        look = p["look"]
        mean_lum = (radiance.mean(-1) * hit).sum(1) / hit.sum(1).clamp_min(1)
        exposure = look[:, LOOK_COLUMN["exposure"]] / mean_lum.clamp_min(1e-4)
        img = radiance * exposure[:, None, None] * look[:, None, 1:4]  # white balance
        img = torch.where(hit[..., None], img, sky(d, p["sky"]))
        img = img.clamp(0, 1) ** (1 / 2.2)
        rgb = img.transpose(1, 2).reshape(B, 3, H, W)

        depth_exact = torch.where(hit, t, torch.zeros_like(t)).reshape(B, 1, H, W)
        gens = [torch.Generator(device=dev).manual_seed((int(s) * 2654435761 + 97) % (2 ** 63)) for s in seeds]
        rgb = camera_effects(rgb, look, gens)
        depth = sensor_depth(depth_exact, albedo, spec, normal, d, look, gens, noise=self.sensor_noise,
                             holes=self.holes)
        return {"rgb": rgb.contiguous(), "depth": depth, "depth_exact": depth_exact, "valid": depth > 0,
                "intrinsics": K.clone()}

    def _trace(self, o: Tensor, d: Tensor, p: Dict[str, Tensor], cam_groups, shadow_groups, seeds: Tensor):
        """Shade rays ``d`` [B, r, 3] from the cameras ``o`` [B, 1, 3].

        Returns:
            t [B, r] (inf = no hit), albedo [B, r, 3] linear, radiance [B, r, 3] linear, specular term [B, r],
            normal [B, r, 3] (world, facing the camera).
        """
        geo = p["geo"]
        t, slot = first_hit(o, d, geo, cam_groups, self.kind == "indoor")
        hit = torch.isfinite(t)
        t_safe = torch.where(hit, t, torch.ones_like(t))
        pos = o + t_safe[..., None] * d
        normal, uv = surface(pos, torch.gather(geo, 1, slot[..., None].expand(-1, -1, G)))
        normal = torch.where((normal * d).sum(-1, keepdim=True) > 0, -normal, normal)  # face the camera
        mats = torch.gather(p["mats"], 1, slot[..., None].expand(-1, -1, M))
        albedo, spec, shininess = texture(uv, mats, slot, seeds, self._atlas)
        radiance, spec_total = direct_light(pos, normal, d, t_safe, albedo, spec, shininess, p["ambient"],
                                            p["lights"], shadow_groups, self.SHADOW_LIGHTS)
        return t, albedo, radiance, spec_total, normal


class SyntheticDataset(torch.utils.data.Dataset):
    """A map-style dataset of synthetic frames: item i is the image of seed ``SPLIT_SEED_BASE[split] + i``.

    The splits use disjoint seeds, so test frames are never seen in training. Rendering happens in ``__getitem__``
    (on the scenes' device); with a CPU ``DataLoader``, use workers. For GPU training, rendering whole batches
    with :meth:`SyntheticScenes.render` on the GPU is faster.

    Args:
        scenes: the generator (default ``SyntheticScenes(**scene_kwargs)``).
        length: number of items (an "epoch").
        split: ``"train"``, ``"val"`` or ``"test"``.
        transform: optional callable applied to each item dict (e.g. augmentation and point sampling).
        image_sizes: optional list of (H, W); each item then gets one of them, chosen by its seed (random image
            sizes; batch such items with ``batch_size=1`` or a collate function that crops, as they differ).
        **scene_kwargs: forwarded to :class:`SyntheticScenes` when ``scenes`` is None.

    Items: the dict of :meth:`SyntheticScenes.render` for one image, without the batch dimension (``rgb``
    [3, H, W], ``depth`` [1, H, W], ``depth_exact``, ``valid``, ``intrinsics`` [3, 3], ``seed``).
    """

    def __init__(self, scenes: Optional[SyntheticScenes] = None, *, length: int = 60000, split: str = "train",
                 transform=None, image_sizes: Optional[Sequence[Tuple[int, int]]] = None, **scene_kwargs):
        if split not in SPLIT_SEED_BASE:
            raise ValueError(f"SyntheticDataset: split must be one of {list(SPLIT_SEED_BASE)}, got {split!r}")
        if length < 0 or length >= (1 << 40):
            raise ValueError(f"SyntheticDataset: length must be in [0, 2^40), got {length}")
        if scenes is not None and (scene_kwargs or image_sizes):
            raise ValueError("SyntheticDataset: give scenes or scene keyword arguments / image_sizes, not both")
        if image_sizes is not None:
            if not image_sizes or "image_size" in scene_kwargs:
                raise ValueError("SyntheticDataset: image_sizes must be a non-empty list and replaces image_size")
            self.sized = [SyntheticScenes(image_size=tuple(hw), **scene_kwargs) for hw in image_sizes]
        else:
            self.sized = [scenes if scenes is not None else SyntheticScenes(**scene_kwargs)]
        self.scenes = self.sized[0]
        self.length, self.split, self.transform = int(length), split, transform

    def __len__(self) -> int:
        return self.length

    def seed(self, i: int) -> int:
        """The seed of item i."""
        if not 0 <= i < self.length:
            raise IndexError(f"SyntheticDataset: index {i} out of range [0, {self.length})")
        return SPLIT_SEED_BASE[self.split] + int(i)

    def __getitem__(self, i: int) -> Dict[str, Tensor]:
        seed = self.seed(i)
        scenes = self.sized[0] if len(self.sized) == 1 else self.sized[
            int(torch.randint(len(self.sized), (1,), generator=torch.Generator().manual_seed(seed ^ 0x5EED)))]
        out = {k: v[0] for k, v in scenes.render([seed]).items()}
        return self.transform(out) if self.transform is not None else out
