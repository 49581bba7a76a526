"""Procedural synthetic RGB-D scenes with exact depth, by analytic ray casting in torch (the embedded default data).

Two kinds of scene:

- ``"indoor"``: a room (floor, four walls, ceiling) with boxes, cylinders and spheres as furniture, lit by 1-4
  point lights near the ceiling (plus an optional directional fill light) and an ambient term.
- ``"outdoor"``: a street: ground plane, buildings and two-box cars, poles, trees (trunk + crown), a far
  background wall around the camera and a sky (no depth), lit by a sun and a sky ambient. For LiDAR patterns.

Everything is randomised per image from its seed: room size, global scene scale, object count, placement, sizes
and materials (procedural textures: plain, checker, stripes, value noise, gradient, marble, tiles, optionally
photos; per-object colours; some surfaces shiny), lights, camera height, pitch, roll and yaw, intrinsics (field of view, aspect,
principal point), exposure, white balance, blur and image noise. Depth is the exact z of the first hit, then a
sensor model adds noise that grows with z and holes at depth edges, on dark, shiny and grazing surfaces and beyond
the range: ``depth`` is what an RGB-D sensor's ground truth looks like, ``depth_exact`` the analytic map.

Determinism: the scene of image i depends only on its seed (drawn on the CPU with ``torch.Generator``), so it is
the same on every device and in every batch composition; the per-pixel noise comes from a generator on the
rendering device seeded from the image seed, so it is reproducible per device (CPU and CUDA draw different noise).
The code path is the same on CPU and GPU (pure torch ops; ``device`` argument).

Speed (measured on the CPU): see :class:`SyntheticScenes`.

World frame used internally: x, z horizontal, y up, floor/ground at y = 0, metres. Outputs are in the camera
frame of house style §4.4 (x right, y down, z forward; pixel centres at integer coordinates).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["SyntheticScenes", "SyntheticDataset", "SPLIT_SEED_BASE"]

# Seeds of image i in each split: base + i. The bases are far apart, so the splits never share a seed.
SPLIT_SEED_BASE = {"train": 0, "val": 1 << 40, "test": 2 << 40}

_INF = float("inf")
_EPS = 1e-4
# geometry types of a slot
_PLANE, _BOX, _CYL, _SPHERE, _INNER_CYL = 0, 1, 2, 3, 4
# texture patterns
_N_PATTERNS = 7  # plain, checker, stripes, noise, gradient, marble, tiles; then _PHOTO
_PHOTO = 7  # a photo texture (when the scenes have photos; value noise otherwise)
_PHOTO_SIZE = 256  # photos are square-cropped and resized to this side
# per-slot geometry row: type, centre(3), half-size(3), yaw, normal(3) (planes only), active
_G = 12
# per-slot material row: pattern, colour A(3), colour B(3), frequency, angle, specular, shininess, noise amplitude,
# photo selector in [0, 1)
_M = 13
# per-image camera/sensor parameters ("look" vector); _L[name] is the column of a scalar
_LOOK = ("exposure", "white_balance", "blur", "image_noise", "z_noise_a", "z_noise_b", "edge_threshold",
         "edge_dilation", "edge_hole_p", "dark_threshold", "grazing_cos", "speckle_p", "max_range")
_L = {name: i + (2 if i > 1 else 0) for i, name in enumerate(_LOOK)}  # white_balance takes 3 columns (1..3)


# ---- random helpers (CPU generator, small tensors) ---------------------------------------------------------
def _u(g: torch.Generator, lo: float, hi: float, *shape: int) -> Tensor:
    return lo + (hi - lo) * torch.rand(shape or (1,), generator=g, dtype=torch.float64)


def _ui(g: torch.Generator, lo: int, hi: int) -> int:
    """Uniform integer in [lo, hi]."""
    return int(torch.randint(lo, hi + 1, (1,), generator=g))


def _hsv(h: Tensor, s: Tensor, v: Tensor) -> Tensor:
    """HSV in [0, 1] to RGB [..., 3]."""
    k = torch.stack([torch.full_like(h, 5.0), torch.full_like(h, 3.0), torch.full_like(h, 1.0)], -1)
    kk = (k + h[..., None] * 6.0) % 6.0
    return v[..., None] - v[..., None] * s[..., None] * (torch.minimum(kk, 4.0 - kk).clamp(0, 1))


def _materials(g: torch.Generator, n: int, *, value=(0.05, 0.95), sat=(0.0, 0.8), freq=(0.5, 6.0),
               shiny_p=0.15) -> Tensor:
    """n random materials [n, _M] (colours in sRGB-ish [0, 1]; converted to linear at shading)."""
    h = torch.rand(n, generator=g, dtype=torch.float64)
    s = _u(g, *sat, n) ** 1.5  # mostly muted colours, as real rooms
    v = _u(g, *value, n)
    col_a = _hsv(h, s, v)
    # second colour: a shifted hue/value of the first, or an unrelated one
    h2 = torch.where(torch.rand(n, generator=g) < 0.5, (h + _u(g, -0.1, 0.1, n)) % 1.0,
                     torch.rand(n, generator=g, dtype=torch.float64))
    col_b = _hsv(h2, (s * _u(g, 0.3, 1.5, n)).clamp(0, 1), (v * _u(g, 0.3, 1.6, n)).clamp(0.02, 1))
    pattern = torch.randint(0, _N_PATTERNS + 1, (n,), generator=g).double()  # the same draws with or without photos
    fr = torch.exp(_u(g, math.log(freq[0]), math.log(freq[1]), n))
    angle = _u(g, 0, math.pi, n)
    shiny = (torch.rand(n, generator=g) < shiny_p).double()
    spec = shiny * _u(g, 0.3, 1.0, n)
    shininess = _u(g, 8, 80, n)
    noise_amp = _u(g, 0.0, 0.25, n)
    return torch.cat([pattern[:, None], col_a, col_b, fr[:, None], angle[:, None], spec[:, None],
                      shininess[:, None], noise_amp[:, None], torch.rand(n, 1, generator=g, dtype=torch.float64)], 1)


def _geo(kind: int, centre, half, yaw=0.0, normal=(0.0, 0.0, 0.0), active=1.0) -> Tensor:
    row = torch.zeros(_G, dtype=torch.float64)
    row[0] = kind
    row[1:4] = torch.as_tensor(centre, dtype=torch.float64).reshape(3)
    row[4:7] = torch.as_tensor(half, dtype=torch.float64).reshape(3)
    row[7] = float(yaw)
    row[8:11] = torch.as_tensor(normal, dtype=torch.float64)
    row[11] = float(active)
    return row


def _rot(yaw: float, pitch: float, roll: float) -> Tensor:
    """Camera-to-world rotation: columns are the camera's right, down and forward axes in world coordinates.

    At zero angles the camera looks along world -z with +y up (so right = +x, down = -y, forward = -z, a proper
    rotation). Pitch > 0 looks up; yaw turns about world y; roll turns about the optical axis.
    """
    cy, sy, cp, sp, cr, sr = (math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll),
                              math.sin(roll))
    Ry = torch.tensor([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]], dtype=torch.float64)
    Rx = torch.tensor([[1, 0, 0], [0, cp, -sp], [0, sp, cp]], dtype=torch.float64)  # about world x
    base = torch.tensor([[1, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=torch.float64)  # right, down, forward
    Rz = torch.tensor([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]], dtype=torch.float64)  # roll in the camera frame
    return Ry @ Rx @ base @ Rz


def _clear_of(cam: Tensor, geo: Tensor, margin: float) -> bool:
    """Whether the camera is at least ``margin`` outside the primitive (so it never starts inside furniture)."""
    kind, c, h, yaw = int(geo[0]), geo[1:4], geo[4:7], float(geo[7])
    rel = cam - c
    if kind == _BOX:
        cs, sn = math.cos(yaw), math.sin(yaw)
        loc = torch.stack([cs * rel[0] - sn * rel[2], rel[1], sn * rel[0] + cs * rel[2]])
        return bool(torch.linalg.norm((loc.abs() - h).clamp_min(0)) > margin)
    if kind == _CYL:
        radial = torch.linalg.norm(rel[[0, 2]]) - h[0]
        vertical = (rel[1].abs() - h[1]).clamp_min(0)
        return bool(torch.hypot(radial.clamp_min(0), vertical) > margin)
    return bool(torch.linalg.norm(rel) - h[0] > margin)


def _shipped_photos() -> list:
    """Photos that installed packages ship (none is required): matplotlib's sample data, skimage.data."""
    found = []
    try:
        import matplotlib

        folder = Path(matplotlib.get_data_path()) / "sample_data"
        found += [folder / n for n in ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png") if (folder / n).is_file()]
    except ImportError:
        pass
    try:
        import skimage.data as sd

        for name in ("astronaut", "coffee", "chelsea", "rocket", "brick", "grass", "gravel", "camera", "text"):
            try:
                found.append(getattr(sd, name)())
            except Exception:  # noqa: BLE001 - an image that would need a download, or a removed one: skip it
                continue
    except ImportError:
        pass
    return found


def _load_photos(spec) -> list:
    """Photos as float [3, S, S] tensors in [0, 1] (sRGB), square-cropped and resized to _PHOTO_SIZE."""
    if spec is False or spec is None:
        return []
    if isinstance(spec, str) and spec == "auto":
        items = _shipped_photos()
    elif isinstance(spec, (str, Path)):
        folder = Path(spec)
        if not folder.is_dir():
            raise FileNotFoundError(f"SyntheticScenes: photo_textures folder not found: {folder}")
        items = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif"))
        if not items:
            raise ValueError(f"SyntheticScenes: photo_textures folder {folder} holds no images")
    else:
        items = list(spec)
    out = []
    for item in items:
        if isinstance(item, (str, Path)):
            from .formats import read_rgb

            item = read_rgb(item)
        t = torch.as_tensor(item)
        if t.dim() == 2:
            t = t[..., None].expand(-1, -1, 3)
        if t.dim() == 3 and t.shape[-1] in (3, 4) and t.shape[0] not in (3, 4):
            t = t[..., :3].permute(2, 0, 1)
        if t.dim() != 3 or t.shape[0] != 3:
            raise ValueError(f"SyntheticScenes: a photo texture must be [H, W, 3] or [3, H, W], got {list(t.shape)}")
        t = t.float() / 255.0 if not t.is_floating_point() else t.float()
        side = min(t.shape[1:])
        top, left = (t.shape[1] - side) // 2, (t.shape[2] - side) // 2
        sq = t[:, top:top + side, left:left + side][None]
        out.append(F.interpolate(sq, size=(_PHOTO_SIZE, _PHOTO_SIZE), mode="bilinear", antialias=True,
                                 align_corners=False)[0].clamp(0, 1))
    return out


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
                 photo_textures=False):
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
        self.sensor_noise, self.holes = sensor_noise, holes
        self.max_objects = tuple(max_objects) if max_objects is not None else (
            (8, 3, 3) if kind == "indoor" else (18, 6, 4))
        if len(self.max_objects) != 3 or min(self.max_objects) < 0:
            raise ValueError(f"SyntheticScenes: max_objects must be 3 counts >= 0, got {max_objects}")
        photos = _load_photos(photo_textures)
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
    def _intrinsics(self, g: torch.Generator) -> Tensor:
        H, W = self.image_size
        fov = math.radians(float(_u(g, *self.fov_range)))
        fx = (W / 2) / math.tan(fov / 2)
        fy = fx * float(_u(g, 0.97, 1.03))
        cx = (W - 1) / 2 + float(_u(g, -0.04, 0.04)) * W
        cy = (H - 1) / 2 + float(_u(g, -0.04, 0.04)) * H
        return torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=torch.float64)

    def _sample(self, seed: int) -> Dict[str, Tensor]:
        g = torch.Generator().manual_seed(seed)
        lo, hi = self.scale_range
        scale = math.exp(float(_u(g, math.log(lo), math.log(hi))))
        K = self._intrinsics(g)
        if self.kind == "indoor":
            scene = self._sample_indoor(g, scale)
        else:
            scene = self._sample_outdoor(g, math.sqrt(scale))
        scene["K"] = K
        indoor = self.kind == "indoor"
        look = {"exposure": _u(g, 0.12, 0.35), "white_balance": _u(g, 0.92, 1.08, 3), "blur": _u(g, 0.0, 0.9),
                "image_noise": _u(g, 0.0, 0.02),
                # depth noise sigma = a z + b z^2: Kinect-like indoors, a few cm (LiDAR-like) outdoors
                "z_noise_a": _u(g, 0.0, 0.008) if indoor else _u(g, 0.0, 0.001),
                "z_noise_b": _u(g, 0.0, 0.0025) if indoor else _u(g, 0.0, 0.0),
                "edge_threshold": _u(g, 0.02, 0.1), "edge_dilation": _u(g, 0, 3).floor(),
                "edge_hole_p": _u(g, 0.3, 1.0), "dark_threshold": _u(g, 0.0, 0.06),
                "grazing_cos": _u(g, 0.0, 0.12), "speckle_p": _u(g, 0.0, 0.01),
                "max_range": _u(g, 6.0, 12.0) if indoor else _u(g, 60.0, 120.0)}
        scene["look"] = torch.cat([look[k] for k in _LOOK])
        return scene

    def _pack(self, env: list, objects: list, mats_env: Tensor, g: torch.Generator,
              **material_kw) -> Tuple[Tensor, Tensor]:
        """Geometry [P, _G] and materials [P, _M] of all slots: environment, then boxes, cylinders, spheres (each
        type padded with inactive slots to its maximum count)."""
        nb, nc, ns = self.max_objects
        rows = list(env)
        for kind, n in ((_BOX, nb), (_CYL, nc), (_SPHERE, ns)):
            mine = [o for o in objects if int(o[0]) == kind][:n]
            rows += mine + [_geo(kind, (0, -1e3, 0), (1e-3, 1e-3, 1e-3), active=0.0)] * (n - len(mine))
        geo = torch.stack(rows)
        mats = torch.cat([mats_env, _materials(g, nb + nc + ns, **material_kw)])
        return geo, mats

    def _sample_indoor(self, g: torch.Generator, s: float) -> Dict[str, Tensor]:
        Lx, Lz = float(_u(g, 2.5, 8.0)) * s, float(_u(g, 2.5, 8.0)) * s
        Ly = float(_u(g, 2.3, 3.2)) * s
        cam = torch.tensor([float(_u(g, 0.3 * s, Lx - 0.3 * s)), min(float(_u(g, 0.6, 1.9)) * s, Ly - 0.25 * s),
                            float(_u(g, 0.3 * s, Lz - 0.3 * s))], dtype=torch.float64)
        # Look into the room (as people take photos), toward a point of its inner part, or anywhere sometimes.
        if torch.rand(1, generator=g) < 0.8:
            target = torch.tensor([float(_u(g, 0.3, 0.7)) * Lx, 0.0, float(_u(g, 0.3, 0.7)) * Lz], dtype=torch.float64)
            to = target - cam
            yaw = math.atan2(-float(to[0]), -float(to[2])) + math.radians(float(_u(g, -30, 30)))
        else:
            yaw = float(_u(g, -math.pi, math.pi))
        R = _rot(yaw, math.radians(float(_u(g, -35, 10))), math.radians(float(_u(g, -4, 4))))
        forward = torch.tensor([-math.sin(yaw), 0.0, -math.cos(yaw)], dtype=torch.float64)
        rightward = torch.tensor([math.cos(yaw), 0.0, -math.sin(yaw)], dtype=torch.float64)

        def spot() -> Tuple[float, float]:
            """A floor position: half the time in front of the camera (so furniture is seen), else anywhere."""
            if torch.rand(1, generator=g) < 0.5:
                q = cam + forward * float(_u(g, 0.8, 4.0)) * s + rightward * float(_u(g, -1.5, 1.5)) * s
                return float(q[0].clamp(0, Lx)), float(q[2].clamp(0, Lz))
            return float(_u(g, 0, Lx)), float(_u(g, 0, Lz))

        env = []  # the six room faces; slot 2a + (d_a > 0) is the face hit by rays going - / + along axis a
        size = (Lx, Ly, Lz)
        for a in range(3):
            for upper in (0, 1):
                n = [0.0, 0.0, 0.0]
                n[a] = 1.0 if upper == 0 else -1.0  # inward normals
                c = [Lx / 2, Ly / 2, Lz / 2]
                c[a] = 0.0 if upper == 0 else size[a]
                env.append(_geo(_PLANE, c, (0, 0, 0), normal=n))
        nb, nc, ns = self.max_objects
        objects = []
        for _ in range(_ui(g, min(2, nb), nb)):
            hx, hz = float(_u(g, 0.15, 0.8)) * s, float(_u(g, 0.15, 0.8)) * s
            hy = float(_u(g, 0.15, 0.9)) * s
            box_yaw = 0.0 if torch.rand(1, generator=g) < 0.6 else float(_u(g, 0, math.pi))
            x, z = spot()
            if torch.rand(1, generator=g) < 0.3:  # against a wall, as much furniture
                if torch.rand(1, generator=g) < 0.5:
                    x = hx if x < Lx / 2 else Lx - hx
                else:
                    z = hz if z < Lz / 2 else Lz - hz
                box_yaw = 0.0
            y0 = 0.0 if torch.rand(1, generator=g) < 0.85 else float(_u(g, 0.3, 1.2)) * s  # shelves
            objects.append(_geo(_BOX, (x, y0 + hy, z), (hx, hy, hz), yaw=box_yaw))
        for _ in range(_ui(g, 0, nc)):
            r, hh = float(_u(g, 0.05, 0.4)) * s, float(_u(g, 0.15, 1.0)) * s
            x, z = spot()
            objects.append(_geo(_CYL, (x, hh, z), (r, hh, r)))
        for _ in range(_ui(g, 0, ns)):
            r = float(_u(g, 0.1, 0.5)) * s
            y = r + (0.0 if torch.rand(1, generator=g) < 0.6 else float(_u(g, 0.0, 1.2)) * s)
            x, z = spot()
            objects.append(_geo(_SPHERE, (x, y, z), (r, r, r)))
        objects = [o for o in objects if _clear_of(cam, o, 0.25 * s)]
        mats_env = _materials(g, 6, value=(0.2, 0.95), freq=(0.3, 3.0), shiny_p=0.1)
        geo, mats = self._pack(env, objects, mats_env, g)
        n_lights = _ui(g, 1, 3)
        # rows: type (0 off, 1 point, 2 directional), position or direction (3), rgb intensity (3), range
        lights = torch.zeros(4, 8, dtype=torch.float64)
        for i in range(n_lights):
            warm = float(_u(g, -0.15, 0.15))
            lights[i, 0] = 1
            lights[i, 1:4] = torch.tensor([float(_u(g, 0.1, 0.9)) * Lx, Ly - float(_u(g, 0.05, 0.6)) * s,
                                           float(_u(g, 0.1, 0.9)) * Lz])
            lights[i, 4:7] = float(_u(g, 0.5, 1.5)) * torch.tensor([1 + warm, 1.0, 1 - warm])
            lights[i, 7] = float(_u(g, 1.5, 4.0)) * s
        lights[:n_lights] = lights[:n_lights][lights[:n_lights, 4:7].mean(1).argsort(descending=True)]  # shadows
        if torch.rand(1, generator=g) < 0.5:  # unshadowed directional fill light, e.g. a window
            d = torch.randn(3, generator=g, dtype=torch.float64)
            d[1] = -abs(float(d[1])) - 0.3
            lights[3, 0], lights[3, 1:4] = 2, d / torch.linalg.norm(d)
            lights[3, 4:7] = float(_u(g, 0.2, 0.8))
        ambient = float(_u(g, 0.05, 0.35)) * torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64) \
            * _u(g, 0.9, 1.1, 3)
        return {"cam": cam, "R": R, "geo": geo, "mats": mats, "lights": lights, "ambient": ambient,
                "sky": torch.zeros(6, dtype=torch.float64)}

    def _sample_outdoor(self, g: torch.Generator, s: float) -> Dict[str, Tensor]:
        road = float(_u(g, 3.0, 8.0)) * s  # half width of the street
        cam = torch.tensor([float(_u(g, -0.6, 0.6)) * road, float(_u(g, 1.4, 2.2)) * s, 0.0], dtype=torch.float64)
        yaw = float(_u(g, -0.35, 0.35)) + (math.pi if torch.rand(1, generator=g) < 0.5 else 0.0)
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        R = _rot(yaw, math.radians(float(_u(g, -8, 5))), math.radians(float(_u(g, -2, 2))))
        bg_r, bg_h = float(_u(g, 80, 200)) * s, float(_u(g, 8, 40)) * s
        env = [_geo(_PLANE, (0, 0, 0), (0, 0, 0), normal=(0, 1, 0)),
               _geo(_INNER_CYL, (float(cam[0]), bg_h / 2, 0.0), (bg_r, bg_h / 2, bg_r))]
        nb, nc, ns = self.max_objects
        ahead = -1.0 if abs(yaw) < math.pi / 2 else 1.0  # the camera looks along -z (yaw ~ 0) or +z (yaw ~ pi)
        objects = []
        n_cars = min(_ui(g, 0, 4), nb // 3)
        for side in (-1.0, 1.0):  # building frontages along both sides of the street
            z = float(_u(g, -15, 5)) * s
            setback = road + float(_u(g, 1.5, 5.0)) * s
            while z < 90 * s and len(objects) < nb - 2 * n_cars:
                hz, hx, hy = float(_u(g, 3, 12)) * s, float(_u(g, 3, 10)) * s, float(_u(g, 2.5, 12)) * s
                if torch.rand(1, generator=g) < 0.85:
                    objects.append(_geo(_BOX, (side * (setback + hx + float(_u(g, 0, 2)) * s), hy, ahead * (z + hz)),
                                        (hx, hy, hz), yaw=float(_u(g, -0.05, 0.05))))
                z += 2 * hz + float(_u(g, 0, 6)) * s
        for _ in range(n_cars):  # a car is a body box and a cabin box
            k = float(_u(g, 0.85, 1.3))
            x, z = float(_u(g, -road + 1.0, road - 1.0)), ahead * float(_u(g, 4, 50)) * s
            yaw_c = float(_u(g, -0.15, 0.15)) + (math.pi / 2 if torch.rand(1, generator=g) < 0.1 else 0.0)
            objects.append(_geo(_BOX, (x, 0.25 + 0.45 * k, z), (0.9 * k, 0.45 * k, 2.2 * k), yaw=yaw_c))
            objects.append(_geo(_BOX, (x, 0.25 + 1.2 * k, z), (0.8 * k, 0.3 * k, 1.2 * k), yaw=yaw_c))
        n_trees = _ui(g, 0, min(nc, ns))
        for i in range(_ui(g, 0, nc)):
            side = 1.0 if torch.rand(1, generator=g) < 0.5 else -1.0
            x, z = side * (road + float(_u(g, 0.3, 2.0)) * s), ahead * float(_u(g, 2, 60)) * s
            if i < n_trees:  # a tree is a trunk cylinder and a crown sphere
                r, hh = float(_u(g, 0.1, 0.3)) * s, float(_u(g, 1.0, 2.0)) * s
                crown = float(_u(g, 1.0, 2.5)) * s
                objects.append(_geo(_CYL, (x, hh, z), (r, hh, r)))
                objects.append(_geo(_SPHERE, (x, 2 * hh + 0.7 * crown, z), (crown, crown, crown)))
            else:  # pole
                r, hh = float(_u(g, 0.05, 0.2)) * s, float(_u(g, 1.5, 4.5)) * s
                objects.append(_geo(_CYL, (x, hh, z), (r, hh, r)))
        objects = [o for o in objects if _clear_of(cam, o, 1.0 * s)]
        mats_env = torch.cat([_materials(g, 1, value=(0.15, 0.5), sat=(0, 0.2), freq=(0.5, 3.0), shiny_p=0.0),
                              _materials(g, 1, value=(0.2, 0.7), freq=(0.02, 0.2), shiny_p=0.0)])
        mats_env[:, 0] = torch.tensor([3.0, 3.0]) if torch.rand(1, generator=g) < 0.7 else mats_env[:, 0]
        geo, mats = self._pack(env, objects, mats_env, g, freq=(0.3, 4.0), shiny_p=0.2)
        lights = torch.zeros(4, 8, dtype=torch.float64)
        el, az = math.radians(float(_u(g, 15, 75))), float(_u(g, -math.pi, math.pi))
        lights[0, 0] = 2
        lights[0, 1:4] = -torch.tensor([math.cos(el) * math.cos(az), math.sin(el), math.cos(el) * math.sin(az)])
        lights[0, 4:7] = float(_u(g, 0.8, 1.6)) * torch.tensor([1.0, 0.97, 0.9])
        sky_top = _hsv(_u(g, 0.55, 0.65), _u(g, 0.2, 0.7), _u(g, 0.6, 1.0))[0]
        sky_bottom = (sky_top + _u(g, 0.2, 0.5)).clamp(0, 1)
        ambient = float(_u(g, 0.2, 0.5)) * (0.5 + 0.5 * sky_top)
        return {"cam": cam, "R": R, "geo": geo, "mats": mats, "lights": lights, "ambient": ambient,
                "sky": torch.cat([sky_top, sky_bottom])}

    # ---- rendering (device, batched) -------------------------------------------------------------------------
    def _render(self, p: Dict[str, Tensor], seeds: Tensor) -> Dict[str, Tensor]:
        H, W = self.image_size
        dev = self.device
        B = p["K"].shape[0]
        K, R, cam, geo = p["K"], p["R"], p["cam"], p["geo"]
        v, u = torch.meshgrid(torch.arange(H, device=dev, dtype=torch.float32),
                              torch.arange(W, device=dev, dtype=torch.float32), indexing="ij")
        u, v = u.reshape(1, -1), v.reshape(1, -1)
        xn = (u - K[:, 0, 2, None]) / K[:, 0, 0, None]
        yn = (v - K[:, 1, 2, None]) / K[:, 1, 1, None]
        d_cam = torch.stack([xn, yn, torch.ones_like(xn)], -1)  # [B, R, 3], z = 1 so that t is the depth
        d = d_cam @ R.transpose(1, 2)  # world directions
        active = geo[..., 11] > 0
        cam_groups = self._groups(geo, active & self._in_frustum(geo, cam, R, K))
        shadow_groups = self._groups(geo, active)
        # Rays go through in chunks: the [B, objects, rays] temporaries then stay in the CPU caches, which is
        # several times faster than whole-image passes (on a GPU, one chunk is the whole image).
        step = H * W if dev.type != "cpu" else max(1, self.CHUNK_RAYS // max(B, 1))
        parts = [self._trace(cam[:, None, :], d[:, i:i + step], p, cam_groups, shadow_groups, seeds)
                 for i in range(0, H * W, step)]
        t, albedo, radiance, spec, normal = (torch.cat(x, 1) for x in zip(*parts))
        hit = torch.isfinite(t)

        look = p["look"]
        mean_lum = (radiance.mean(-1) * hit).sum(1) / hit.sum(1).clamp_min(1)
        exposure = look[:, _L["exposure"]] / mean_lum.clamp_min(1e-4)
        img = radiance * exposure[:, None, None] * look[:, None, 1:4]  # white balance
        img = torch.where(hit[..., None], img, self._sky(d, p["sky"]))
        img = img.clamp(0, 1) ** (1 / 2.2)
        rgb = img.transpose(1, 2).reshape(B, 3, H, W)

        depth_exact = torch.where(hit, t, torch.zeros_like(t)).reshape(B, 1, H, W)
        gens = [torch.Generator(device=dev).manual_seed((int(s) * 2654435761 + 97) % (2 ** 63)) for s in seeds]
        rgb = self._camera_effects(rgb, look, gens)
        depth = self._sensor(depth_exact, albedo, spec, normal, d, look, gens)
        return {"rgb": rgb.contiguous(), "depth": depth, "depth_exact": depth_exact, "valid": depth > 0,
                "intrinsics": K.clone()}

    CHUNK_RAYS = 65536  # rays per chunk on the CPU (all images of the batch together)
    SHADOW_LIGHTS = 1  # the key (strongest) light casts shadows, the others do not: each costs a full ray pass

    def _trace(self, o: Tensor, d: Tensor, p: Dict[str, Tensor], cam_groups, shadow_groups, seeds: Tensor):
        """Shade rays ``d`` [B, r, 3] from the cameras ``o`` [B, 1, 3].

        Returns:
            t [B, r] (inf = no hit), albedo [B, r, 3] linear, radiance [B, r, 3] linear, specular term [B, r],
            normal [B, r, 3] (world, facing the camera).
        """
        geo = p["geo"]
        t_env = self._hit_env(o, d, geo)
        t_obj, slot_obj = self._hit_groups(o, d, cam_groups)
        t, j = torch.cat([t_env, t_obj], 1).min(1)
        E = t_env.shape[1]
        slot = torch.where(j < E, j, torch.gather(slot_obj, 1, (j - E).clamp_min(0)) if slot_obj.shape[1] else j)
        hit = torch.isfinite(t)
        t_safe = torch.where(hit, t, torch.ones_like(t))
        pos = o + t_safe[..., None] * d
        normal, uv = self._surface(pos, torch.gather(geo, 1, slot[..., None].expand(-1, -1, _G)))
        normal = torch.where((normal * d).sum(-1, keepdim=True) > 0, -normal, normal)  # face the camera
        mats = torch.gather(p["mats"], 1, slot[..., None].expand(-1, -1, _M))
        albedo, spec, shininess = self._texture(uv, mats, slot, seeds, self._atlas)

        view = -F.normalize(d, dim=-1)
        radiance = albedo * p["ambient"][:, None, :]
        spec_total = torch.zeros_like(t)
        lights = p["lights"]
        pos_off = pos + normal * (_EPS + 1e-4 * t_safe[..., None])
        for li in range(lights.shape[1]):
            L = lights[:, li]
            on = L[:, 0] > 0
            if not bool(on.any()):
                continue
            point = (L[:, 0] == 1)[:, None]
            to_light = torch.where(point[..., None], L[:, None, 1:4] - pos, -L[:, None, 1:4].expand_as(pos))
            dist = to_light.norm(dim=-1).clamp_min(1e-6)
            ldir = to_light / dist[..., None]
            atten = torch.where(point, 1.0 / (1.0 + (dist / L[:, 7, None].clamp_min(1e-3)) ** 2),
                                torch.ones_like(dist))
            ndotl = (normal * ldir).sum(-1).clamp_min(0)
            w = on[:, None].float() * atten
            if self.shadows and li < self.SHADOW_LIGHTS:
                ray = torch.where(point[..., None], to_light, ldir * 1e4)  # t < 1: occluded before the light
                occl, _ = self._hit_groups(pos_off, ray, shadow_groups)
                if occl.shape[1]:
                    w = w * (occl.amin(1) >= 1.0).float()
            radiance = radiance + albedo * (w * ndotl)[..., None] * L[:, None, 4:7]
            half = F.normalize(ldir + view, dim=-1)
            s_term = spec * (normal * half).sum(-1).clamp_min(0) ** shininess * w * (ndotl > 0).float()
            spec_total = spec_total + s_term * L[:, 4:7].mean(-1, keepdim=True)
        return t, albedo, radiance + spec_total[..., None], spec_total, normal

    def _groups(self, geo: Tensor, use: Tensor):
        """Per object type, the slots to intersect: rows [B, n, G] and their slot indices [B, n].

        Slots where ``use`` [B, P] is False are moved to the back and cut, down to the largest count of the
        batch (padding rows are inactive), so culled and inactive objects cost nothing.
        """
        E = 6 if self.kind == "indoor" else 2
        groups, start = [], E
        for kind, n in zip((_BOX, _CYL, _SPHERE), self.max_objects):
            if n:
                u = use[:, start:start + n]
                keep = int(u.sum(1).max())
                if keep:
                    order = torch.argsort((~u).to(torch.uint8), dim=1, stable=True)[:, :keep] + start
                    rows = torch.gather(geo, 1, order[..., None].expand(-1, -1, _G)).clone()
                    rows[..., 11] = torch.gather(use, 1, order).to(rows.dtype)
                    groups.append((kind, rows, order))
            start += n
        return groups

    def _in_frustum(self, geo: Tensor, cam: Tensor, R: Tensor, K: Tensor) -> Tensor:
        """Whether each slot's bounding sphere may reach the view frustum, bool [B, P] (conservative)."""
        H, W = self.image_size
        c = (geo[..., 1:4] - cam[:, None]) @ R  # camera frame: R's columns are the camera axes
        rad = geo[..., 4:7].norm(dim=-1)
        xs = torch.stack([(-0.5 - K[:, 0, 2]) / K[:, 0, 0], (W - 0.5 - K[:, 0, 2]) / K[:, 0, 0]], -1)
        ys = torch.stack([(-0.5 - K[:, 1, 2]) / K[:, 1, 1], (H - 0.5 - K[:, 1, 2]) / K[:, 1, 1]], -1)
        inside = c[..., 2] > -rad
        for axis, bounds in ((0, xs), (1, ys)):
            for side, sign in ((0, -1.0), (1, 1.0)):
                e = bounds[:, side, None]  # the plane coordinate = e z, outward normal (sign, -sign e)
                dist = (sign * c[..., axis] - sign * e * c[..., 2]) / torch.sqrt(1 + e * e)
                inside &= dist <= rad
        return inside

    # ---- intersections -------------------------------------------------------------------------------------
    def _hit_env(self, o: Tensor, d: Tensor, geo: Tensor) -> Tensor:
        """Room faces (indoor: 6 slots) or ground + background (outdoor: 2 slots), [B, E, R]; the camera is inside."""
        if self.kind == "indoor":
            # the room spans [0, size] on each axis; the side-1 faces' centres hold the size on their axis
            size = torch.stack([geo[:, 1, 1], geo[:, 3, 2], geo[:, 5, 3]], -1)
            bound = torch.where(d > 0, size[:, None, :], torch.zeros_like(d))
            t_axes = (bound - o) / _safe(d)  # [B, R, 3]
            t_axes = torch.where(t_axes > 0, t_axes, torch.full_like(t_axes, _INF))
            t_min, axis = t_axes.min(-1)
            slot = 2 * axis + (torch.gather(d, -1, axis[..., None])[..., 0] > 0).long()
            faces = torch.arange(6, device=d.device)[None, :, None]
            return torch.where(slot[:, None, :] == faces, t_min[:, None, :], torch.full_like(t_min[:, None], _INF))
        ground = torch.where(d[..., 1] < -1e-9, -o[..., 1] / _safe(d[..., 1]), torch.full_like(d[..., 1], _INF))
        c, h = geo[:, 1, 1:4], geo[:, 1, 4:7]
        rel = o - c[:, None]
        a = d[..., 0] ** 2 + d[..., 2] ** 2
        b = rel[..., 0] * d[..., 0] + rel[..., 2] * d[..., 2]
        cc = rel[..., 0] ** 2 + rel[..., 2] ** 2 - h[:, None, 0] ** 2
        t_bg = (-b + torch.sqrt((b * b - a * cc).clamp_min(0))) / a.clamp_min(1e-12)
        y = o[..., 1] + t_bg * d[..., 1]
        t_bg = torch.where((y >= 0) & (y <= 2 * h[:, None, 1]), t_bg, torch.full_like(t_bg, _INF))
        return torch.stack([ground, t_bg], 1)

    @staticmethod
    def _hit_groups(o: Tensor, d: Tensor, groups) -> Tuple[Tensor, Tensor]:
        """Ray parameter t [B, n, r] of the first hit with each object of ``groups`` (inf = miss) and the slots [B, n].

        ``o`` is [B, 1, 3] (camera rays) or [B, r, 3] (shadow rays); ``d`` is [B, r, 3] (not normalised).
        """
        o4, d4 = o[:, None], d[:, None]  # [B, 1, r|1, 3]
        ts, slots = [], []
        for kind, rows, slot in groups:
            gr = rows[:, :, None]  # [B, n, 1, G]
            active = gr[..., 11] > 0
            if kind == _BOX:
                ts.append(_hit_box(o4, d4, gr[..., 1:4], gr[..., 4:7], gr[..., 7], active))
            elif kind == _CYL:
                ts.append(_hit_cylinder(o4, d4, gr[..., 1:4], gr[..., 4:7], active))
            else:
                ts.append(_hit_sphere(o4, d4, gr[..., 1:4], gr[..., 4], active))
            slots.append(slot)
        if not ts:
            B, r = d.shape[:2]
            return d.new_zeros(B, 0, r), torch.zeros(B, 0, dtype=torch.long, device=d.device)
        return torch.cat(ts, 1), torch.cat(slots, 1)

    # ---- surfaces, textures, lights ------------------------------------------------------------------------
    @staticmethod
    def _surface(pos: Tensor, g: Tensor) -> Tuple[Tensor, Tensor]:
        """World normal [B, R, 3] and 2D texture coordinates [B, R, 2] (metres) at each hit."""
        kind = g[..., 0].round().long()
        c, h, yaw = g[..., 1:4], g[..., 4:7], g[..., 7]
        rel = pos - c
        cs, sn = torch.cos(yaw), torch.sin(yaw)
        # box: local frame (rotation by -yaw about y), face = the axis closest to the boundary
        loc = torch.stack([cs * rel[..., 0] - sn * rel[..., 2], rel[..., 1], sn * rel[..., 0] + cs * rel[..., 2]], -1)
        q = loc / h.clamp_min(1e-6)
        ax = q.abs().argmax(-1)
        n_loc = F.one_hot(ax, 3).to(pos.dtype) * torch.sign(torch.gather(q, -1, ax[..., None]))
        n_box = torch.stack([cs * n_loc[..., 0] + sn * n_loc[..., 2], n_loc[..., 1],
                             -sn * n_loc[..., 0] + cs * n_loc[..., 2]], -1)
        uv_box = _drop_axis(loc, ax)
        # planes: stored normal, texture = the two other world coordinates
        n_plane = g[..., 8:11]
        uv_plane = _drop_axis(pos, n_plane.abs().argmax(-1))
        # cylinders: side or cap, whichever surface the point is closer to
        radial = torch.sqrt(rel[..., 0] ** 2 + rel[..., 2] ** 2).clamp_min(1e-9)
        r = h[..., 0]
        side = (radial - r).abs() <= (rel[..., 1].abs() - h[..., 1]).abs()
        n_side = torch.stack([rel[..., 0] / radial, torch.zeros_like(radial), rel[..., 2] / radial], -1)
        n_cap = torch.stack([torch.zeros_like(radial), torch.sign(rel[..., 1]), torch.zeros_like(radial)], -1)
        angle = torch.atan2(rel[..., 2], rel[..., 0])
        uv_round = torch.stack([angle * r, rel[..., 1]], -1)
        n_cyl = torch.where(side[..., None], n_side, n_cap)
        uv_cyl = torch.where(side[..., None], uv_round, torch.stack([rel[..., 0], rel[..., 2]], -1))
        n_sph = rel / h[..., :1].clamp_min(1e-6)
        uv_sph = torch.stack([angle * r, torch.asin((rel[..., 1] / r.clamp_min(1e-6)).clamp(-1, 1)) * r], -1)
        n_in = -n_side
        normal = torch.where((kind == _BOX)[..., None], n_box, n_plane)
        normal = torch.where((kind == _CYL)[..., None], n_cyl, normal)
        normal = torch.where((kind == _SPHERE)[..., None], n_sph, normal)
        normal = torch.where((kind == _INNER_CYL)[..., None], n_in, normal)
        uv = torch.where((kind == _BOX)[..., None], uv_box, uv_plane)
        uv = torch.where((kind == _CYL)[..., None], uv_cyl, uv)
        uv = torch.where((kind == _SPHERE)[..., None], uv_sph, uv)
        uv = torch.where((kind == _INNER_CYL)[..., None], uv_round, uv)
        return F.normalize(normal, dim=-1), uv

    @staticmethod
    def _texture(uv: Tensor, m: Tensor, idx: Tensor, seeds: Tensor,
                 atlas: Optional[Tensor]) -> Tuple[Tensor, Tensor, Tensor]:
        """Albedo [B, R, 3] (linear), specular strength [B, R] and exponent [B, R] from the slot materials.

        ``atlas`` [3, S, T S] holds T photos side by side (or None: photo slots get value noise instead).
        """
        pattern = m[..., 0].round().long()
        photo_slot = pattern == _PHOTO
        pattern = torch.where(photo_slot, torch.full_like(pattern, 3), pattern)
        col_a, col_b = m[..., 1:4], m[..., 4:7]
        freq, ang = m[..., 7:8], m[..., 8]
        rot = torch.stack([torch.cos(ang) * uv[..., 0] - torch.sin(ang) * uv[..., 1],
                           torch.sin(ang) * uv[..., 0] + torch.cos(ang) * uv[..., 1]], -1) * freq
        salt = (idx.to(uv.dtype) * 17.13 + (seeds.to(uv.device) % 9973).to(uv.dtype)[:, None] * 0.731)
        n1 = _fbm(rot, salt, octaves=3)
        su, sv = rot[..., 0], rot[..., 1]
        checker = ((torch.floor(su) + torch.floor(sv)) % 2)
        stripes = (torch.floor(su) % 2)
        grad = 0.5 + 0.5 * torch.sin(su * 0.5)
        marble = 0.5 + 0.5 * torch.sin(su * 2.0 + 6.0 * n1)
        fu, fv = su - torch.floor(su), sv - torch.floor(sv)
        tiles = ((fu < 0.06) | (fv < 0.06)).to(uv.dtype)
        mix = torch.stack([torch.zeros_like(su), checker, stripes, n1, grad, marble, tiles], -1)
        w = torch.gather(mix, -1, pattern[..., None].clamp(0, _N_PATTERNS - 1))
        col = col_a + (col_b - col_a) * w
        fine = _fbm(rot * 8.0 + 3.7, salt + 5.0, octaves=1) - 0.5
        if atlas is not None and bool(photo_slot.any()):
            T = atlas.shape[-1] // atlas.shape[-2]
            which = (m[..., 12] * T).floor().clamp(0, T - 1)
            # one photo per 4 pattern periods; stay half a texel inside each photo so neighbours never bleed in
            half = 0.5 / atlas.shape[-2]
            fu = torch.frac(torch.frac(rot[..., 0] / 4) + 1).clamp(half, 1 - half)
            fv = torch.frac(torch.frac(rot[..., 1] / 4) + 1).clamp(half, 1 - half)
            grid = torch.stack([(which + fu) / T * 2 - 1, fv * 2 - 1], -1).reshape(1, -1, 1, 2)
            photo = F.grid_sample(atlas[None].to(uv.dtype), grid, align_corners=False)[0, :, :, 0].T
            tint = 0.75 + 0.25 * col_a / col_a.amax(-1, keepdim=True).clamp_min(1e-3)
            col = torch.where(photo_slot[..., None], photo.reshape(col.shape) * tint, col)
        col = (col * (1.0 + m[..., 11:12] * 2.0 * fine[..., None])).clamp(0, 1)
        return col ** 2.2, m[..., 9], m[..., 10]

    @staticmethod
    def _sky(d: Tensor, sky: Tensor) -> Tensor:
        """Sky colour [B, R, 3] (linear) by ray elevation; black for indoor scenes (never visible there)."""
        up = (F.normalize(d, dim=-1)[..., 1:2]).clamp(0, 1)
        top, bottom = sky[:, None, 0:3], sky[:, None, 3:6]
        return (bottom + (top - bottom) * up.sqrt()) ** 2.2

    # ---- camera and sensor models --------------------------------------------------------------------------
    @staticmethod
    def _camera_effects(rgb: Tensor, look: Tensor, gens) -> Tensor:
        """Lens blur (per-image Gaussian sigma) and image noise."""
        B, C, H, W = rgb.shape
        sigma = look[:, _L["blur"]].clamp_min(1e-3)
        x = torch.arange(-2, 3, device=rgb.device, dtype=rgb.dtype)
        k1 = torch.exp(-0.5 * (x[None] / sigma[:, None]) ** 2)
        k1 = k1 / k1.sum(-1, keepdim=True)  # [B, 5]
        weight = (k1[:, :, None] * k1[:, None, :]).repeat_interleave(C, 0)[:, None]  # [B*C, 1, 5, 5]
        blurred = F.conv2d(F.pad(rgb.reshape(1, B * C, H, W), (2, 2, 2, 2), mode="replicate"), weight,
                           groups=B * C).reshape(B, C, H, W)
        noise = torch.stack([torch.randn(C, H, W, generator=gg, device=rgb.device) for gg in gens])
        return (blurred + noise * look[:, _L["image_noise"], None, None, None]).clamp(0, 1)

    def _sensor(self, z: Tensor, albedo: Tensor, spec: Tensor, normal: Tensor, d: Tensor, look: Tensor,
                gens) -> Tensor:
        """Sensor-like depth [B, 1, H, W]: noise and holes on top of the exact depth (0 = invalid)."""
        B, _, H, W = z.shape
        col = {k: look[:, i, None, None, None] for k, i in _L.items()}  # [B, 1, 1, 1] each
        valid = z > 0
        out = z
        if self.sensor_noise:
            eps = torch.stack([torch.randn(1, H, W, generator=gg, device=z.device) for gg in gens])
            sigma = col["z_noise_a"] * z + col["z_noise_b"] * z * z
            out = torch.where(valid, (z + sigma * eps).clamp_min(1e-3), z)
        if not self.holes:
            return out
        keep = valid & (z <= col["max_range"])
        # depth edges (discontinuities): inverse depth is affine in (u, v) on a plane, so its second difference
        # (along rows, columns and both diagonals) is 0 on slanted planes at any resolution; requiring a large
        # jump to a neighbour as well leaves creases (room corners), where real sensors do fine, alone
        w = torch.where(valid, 1.0 / z.clamp_min(1e-3), torch.zeros_like(z))
        wp = F.pad(w, (1, 1, 1, 1), mode="replicate")
        curv, jump = torch.zeros_like(z), torch.zeros_like(z)
        for (ay, ax), (by, bx) in (((0, 1), (2, 1)), ((1, 0), (1, 2)), ((0, 0), (2, 2)), ((0, 2), (2, 0))):
            a, b = wp[..., ay:ay + H, ax:ax + W], wp[..., by:by + H, bx:bx + W]
            curv = torch.maximum(curv, (a + b - 2 * w).abs())
            jump = torch.maximum(jump, torch.maximum((a - w).abs(), (b - w).abs()))
        thr = col["edge_threshold"] * w
        edge = valid & (curv > thr) & (jump > 2 * thr)
        for b in range(B):
            k = int(look[b, _L["edge_dilation"]])
            if k > 0:
                edge[b] = F.max_pool2d(edge[b:b + 1].float(), 2 * k + 1, 1, k)[0] > 0
        rand = torch.stack([torch.rand(2, H, W, generator=gg, device=z.device) for gg in gens])
        keep &= ~(edge & (rand[:, :1] < col["edge_hole_p"]))
        lum = albedo.mean(-1).reshape(B, 1, H, W)
        keep &= lum >= col["dark_threshold"] ** 2.2  # dark (low-reflectance) surfaces return no signal
        keep &= spec.reshape(B, 1, H, W) < 0.5  # saturated specular highlights
        cosang = ((normal * F.normalize(d, dim=-1)).sum(-1).abs()).reshape(B, 1, H, W)
        keep &= cosang >= col["grazing_cos"]  # grazing angles
        keep &= rand[:, 1:] >= col["speckle_p"]  # random speckle
        return torch.where(keep, out, torch.zeros_like(out))


# ---- primitive intersections (broadcast over [B, P, R]) -----------------------------------------------------
def _safe(d: Tensor) -> Tensor:
    """d with exact zeros nudged away from 0 (keeping the sign), so 1/d is a large finite number."""
    return torch.where(d.abs() < 1e-12, torch.where(d < 0, -1e-12, 1e-12) + torch.zeros_like(d), d)


def _hit_box(o, d, c, h, yaw, active) -> Tensor:
    rel = o - c
    cs, sn = torch.cos(yaw), torch.sin(yaw)
    ox, oy, oz = cs * rel[..., 0] - sn * rel[..., 2], rel[..., 1], sn * rel[..., 0] + cs * rel[..., 2]
    dx, dy, dz = cs * d[..., 0] - sn * d[..., 2], d[..., 1], sn * d[..., 0] + cs * d[..., 2]
    t_near = torch.full(torch.broadcast_shapes(ox.shape, dx.shape), -_INF, device=d.device, dtype=d.dtype)
    t_far = torch.full_like(t_near, _INF)
    for oo, dd, hh in ((ox, dx, h[..., 0]), (oy, dy, h[..., 1]), (oz, dz, h[..., 2])):
        inv = dd.reciprocal()  # 1/0 = inf gives the right slab answer; a NaN (0 * inf) just misses
        t1, t2 = (-hh - oo) * inv, (hh - oo) * inv
        t_near = torch.maximum(t_near, torch.minimum(t1, t2))
        t_far = torch.minimum(t_far, torch.maximum(t1, t2))
    ok = (t_far >= t_near) & (t_near > _EPS) & active
    return torch.where(ok, t_near, torch.full_like(t_near, _INF))


def _hit_cylinder(o, d, c, h, active) -> Tensor:
    rel = o - c
    r, hh = h[..., 0], h[..., 1]
    a = (d[..., 0] ** 2 + d[..., 2] ** 2).clamp_min(1e-12)
    b = rel[..., 0] * d[..., 0] + rel[..., 2] * d[..., 2]
    cc = rel[..., 0] ** 2 + rel[..., 2] ** 2 - r * r
    disc = b * b - a * cc
    t_side = (-b - torch.sqrt(disc.clamp_min(0))) / a
    y = rel[..., 1] + t_side * d[..., 1]
    t = torch.where((disc >= 0) & (t_side > _EPS) & (y.abs() <= hh), t_side, torch.full_like(t_side, _INF))
    for cap in (hh, -hh):
        tc = (cap - rel[..., 1]) / _safe(d[..., 1])
        x, z = rel[..., 0] + tc * d[..., 0], rel[..., 2] + tc * d[..., 2]
        t = torch.where((tc > _EPS) & (x * x + z * z <= r * r) & (tc < t), tc, t)
    return torch.where(active, t, torch.full_like(t, _INF))


def _hit_sphere(o, d, c, r, active) -> Tensor:
    rel = o - c
    a = (d * d).sum(-1)
    b = (rel * d).sum(-1)
    cc = (rel * rel).sum(-1) - r * r
    disc = b * b - a * cc
    t = (-b - torch.sqrt(disc.clamp_min(0))) / a
    return torch.where((disc >= 0) & (t > _EPS) & active, t, torch.full_like(t, _INF))


def _drop_axis(p: Tensor, axis: Tensor) -> Tensor:
    """The two coordinates of p [..., 3] other than ``axis`` [...] (the face normal's axis), [..., 2]."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    u = torch.where(axis == 0, z, x)
    v = torch.where(axis == 1, z, y)
    return torch.stack([u, v], -1)


def _hash(ix: Tensor, iy: Tensor, salt: Tensor) -> Tensor:
    """Pseudo-random value in [0, 1) per integer lattice point (float sine hash: cheap, device-agnostic code)."""
    return torch.frac(torch.sin(ix * 127.1 + iy * 311.7 + salt * 74.7) * 43758.5453).abs()


def _fbm(p: Tensor, salt: Tensor, octaves: int) -> Tensor:
    """Fractal value noise in [0, 1] at 2D points p [..., 2]."""
    total, amp, norm = torch.zeros_like(p[..., 0]), 1.0, 0.0
    for o in range(octaves):
        q = p * (2.0 ** o)
        i = torch.floor(q)
        f = q - i
        f = f * f * (3 - 2 * f)
        s = salt + o * 13.0
        a = _hash(i[..., 0], i[..., 1], s)
        b = _hash(i[..., 0] + 1, i[..., 1], s)
        c = _hash(i[..., 0], i[..., 1] + 1, s)
        e = _hash(i[..., 0] + 1, i[..., 1] + 1, s)
        val = a + (b - a) * f[..., 0] + (c - a) * f[..., 1] + (a - b - c + e) * f[..., 0] * f[..., 1]
        total = total + amp * val
        norm += amp
        amp *= 0.5
    return total / norm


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
