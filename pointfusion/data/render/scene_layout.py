"""Scene layout: everything random about one image, drawn on the CPU from its seed alone.

:func:`sample_scene` turns a seed into the packed scene of :mod:`.slots` (room or street geometry, materials,
lights, camera pose, intrinsics and the camera/sensor "look" parameters). All draws come from one
``torch.Generator`` seeded with the image seed, in a fixed order, so an image never depends on its batch or the
rendering device. Changing the order or number of draws changes every image of that seed: the training runs and
tests rely on the current sequence. Optional features (doorways) draw from a generator of their own, so turning
them off gives the same images as before they existed.
"""
from __future__ import annotations

import math
from typing import Dict, List, Sequence, Tuple

import torch
from torch import Tensor

from .sensor import LOOK
from .slots import BOX, CYL, INNER_CYL, N_PATTERNS, PLANE, SPHERE, geo_row

__all__ = ["sample_scene", "hsv_to_rgb"]


# ---- random helpers (CPU generator, small tensors) ---------------------------------------------------------
def _u(g: torch.Generator, lo: float, hi: float, *shape: int) -> Tensor:
    """Uniform float64 in [lo, hi), shape ``shape`` (default [1])."""
    return lo + (hi - lo) * torch.rand(shape or (1,), generator=g, dtype=torch.float64)


def _ui(g: torch.Generator, lo: int, hi: int) -> int:
    """Uniform integer in [lo, hi]."""
    return int(torch.randint(lo, hi + 1, (1,), generator=g))


def hsv_to_rgb(h: Tensor, s: Tensor, v: Tensor) -> Tensor:
    """HSV in [0, 1] (each [...]) to RGB [..., 3]."""
    k = torch.stack([torch.full_like(h, 5.0), torch.full_like(h, 3.0), torch.full_like(h, 1.0)], -1)
    kk = (k + h[..., None] * 6.0) % 6.0
    return v[..., None] - v[..., None] * s[..., None] * (torch.minimum(kk, 4.0 - kk).clamp(0, 1))


def _materials(g: torch.Generator, n: int, *, value=(0.05, 0.95), sat=(0.0, 0.8), freq=(0.5, 6.0),
               shiny_p=0.15) -> Tensor:
    """n random materials, float64 [n, M] (colours in sRGB-ish [0, 1]; converted to linear at shading)."""
    h = torch.rand(n, generator=g, dtype=torch.float64)
    s = _u(g, *sat, n) ** 1.5  # mostly muted colours, as real rooms
    v = _u(g, *value, n)
    col_a = hsv_to_rgb(h, s, v)
    # second colour: a shifted hue/value of the first, or an unrelated one
    h2 = torch.where(torch.rand(n, generator=g) < 0.5, (h + _u(g, -0.1, 0.1, n)) % 1.0,
                     torch.rand(n, generator=g, dtype=torch.float64))
    col_b = hsv_to_rgb(h2, (s * _u(g, 0.3, 1.5, n)).clamp(0, 1), (v * _u(g, 0.3, 1.6, n)).clamp(0.02, 1))
    pattern = torch.randint(0, N_PATTERNS + 1, (n,), generator=g).double()  # the same draws with or without photos
    fr = torch.exp(_u(g, math.log(freq[0]), math.log(freq[1]), n))
    angle = _u(g, 0, math.pi, n)
    shiny = (torch.rand(n, generator=g) < shiny_p).double()
    spec = shiny * _u(g, 0.3, 1.0, n)
    shininess = _u(g, 8, 80, n)
    noise_amp = _u(g, 0.0, 0.25, n)
    return torch.cat([pattern[:, None], col_a, col_b, fr[:, None], angle[:, None], spec[:, None],
                      shininess[:, None], noise_amp[:, None], torch.rand(n, 1, generator=g, dtype=torch.float64)], 1)


def _rot(yaw: float, pitch: float, roll: float) -> Tensor:
    """Camera-to-world rotation, float64 [3, 3]: columns are the camera's right, down and forward axes in world
    coordinates.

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
    if kind == BOX:
        cs, sn = math.cos(yaw), math.sin(yaw)
        loc = torch.stack([cs * rel[0] - sn * rel[2], rel[1], sn * rel[0] + cs * rel[2]])
        return bool(torch.linalg.norm((loc.abs() - h).clamp_min(0)) > margin)
    if kind == CYL:
        radial = torch.linalg.norm(rel[[0, 2]]) - h[0]
        vertical = (rel[1].abs() - h[1]).clamp_min(0)
        return bool(torch.hypot(radial.clamp_min(0), vertical) > margin)
    return bool(torch.linalg.norm(rel) - h[0] > margin)


def _pack(env: list, objects: list, mats_env: Tensor, g: torch.Generator, max_objects: Sequence[int],
          **material_kw) -> Tuple[Tensor, Tensor]:
    """Geometry [P, G] and materials [P, M] of all slots: environment, then boxes, cylinders, spheres (each
    type padded with inactive slots to its maximum count)."""
    nb, nc, ns = max_objects
    rows = list(env)
    for kind, n in ((BOX, nb), (CYL, nc), (SPHERE, ns)):
        mine = [o for o in objects if int(o[0]) == kind][:n]
        rows += mine + [geo_row(kind, (0, -1e3, 0), (1e-3, 1e-3, 1e-3), active=0.0)] * (n - len(mine))
    geo = torch.stack(rows)
    mats = torch.cat([mats_env, _materials(g, nb + nc + ns, **material_kw)])
    return geo, mats


# ---- per image: camera and look ------------------------------------------------------------------------------
def _intrinsics(g: torch.Generator, image_size: Tuple[int, int], fov_range: Tuple[float, float]) -> Tensor:
    """Random pinhole intrinsics, float64 [3, 3]: horizontal field of view, aspect and principal point."""
    H, W = image_size
    fov = math.radians(float(_u(g, *fov_range)))
    fx = (W / 2) / math.tan(fov / 2)
    fy = fx * float(_u(g, 0.97, 1.03))
    cx = (W - 1) / 2 + float(_u(g, -0.04, 0.04)) * W
    cy = (H - 1) / 2 + float(_u(g, -0.04, 0.04)) * H
    return torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=torch.float64)


def _look(g: torch.Generator, indoor: bool) -> Tensor:
    """The camera and sensor parameters of one image, float64 [15] in the columns of :data:`.sensor.LOOK_COLUMN`."""
    look = {"exposure": _u(g, 0.12, 0.35), "white_balance": _u(g, 0.92, 1.08, 3), "blur": _u(g, 0.0, 0.9),
            "image_noise": _u(g, 0.0, 0.02),
            # depth noise sigma = a z + b z^2: Kinect-like indoors, a few cm (LiDAR-like) outdoors
            "z_noise_a": _u(g, 0.0, 0.008) if indoor else _u(g, 0.0, 0.001),
            "z_noise_b": _u(g, 0.0, 0.0025) if indoor else _u(g, 0.0, 0.0),
            "edge_threshold": _u(g, 0.02, 0.1), "edge_dilation": _u(g, 0, 3).floor(),
            "edge_hole_p": _u(g, 0.3, 1.0), "dark_threshold": _u(g, 0.0, 0.06),
            "grazing_cos": _u(g, 0.0, 0.12), "speckle_p": _u(g, 0.0, 0.01),
            "max_range": _u(g, 6.0, 12.0) if indoor else _u(g, 60.0, 120.0)}
    return torch.cat([look[k] for k in LOOK])


def sample_scene(seed: int, kind: str, image_size: Tuple[int, int], fov_range: Tuple[float, float],
                 scale_range: Tuple[float, float], max_objects: Sequence[int],
                 doorways: float = 0.0) -> Dict[str, Tensor]:
    """The packed scene of one image (see :mod:`.slots`), float64 tensors on the CPU, from its seed alone.

    Args:
        seed: the image seed (>= 0).
        kind: ``"indoor"`` or ``"outdoor"``.
        image_size: (H, W), for the intrinsics.
        fov_range: horizontal field of view range, degrees.
        scale_range: global scene scale range (log-uniform; outdoor uses its square root).
        max_objects: (boxes, cylinders, spheres) slot counts.
        doorways: probability that an indoor room opens onto a deeper space (:func:`_doorway`); its draws come
            from a generator of their own (seeded from ``seed``), so the rest of the scene does not change.

    Returns:
        dict with ``cam`` [3], ``R`` [3, 3], ``geo`` [P, G], ``mats`` [P, M], ``lights`` [4, 8], ``ambient`` [3],
        ``sky`` [6], ``K`` [3, 3], ``look`` [15].
    """
    g = torch.Generator().manual_seed(seed)
    lo, hi = scale_range
    scale = math.exp(float(_u(g, math.log(lo), math.log(hi))))
    K = _intrinsics(g, image_size, fov_range)
    if kind == "indoor":
        scene = _sample_indoor(g, scale, max_objects)
        if doorways > 0:
            _doorway(torch.Generator().manual_seed(_DOORWAY_SALT + seed), scene, scale, max_objects, doorways)
    else:
        scene = _sample_outdoor(g, math.sqrt(scale), max_objects)
    scene["K"] = K
    scene["look"] = _look(g, kind == "indoor")
    return scene


# ---- indoor: a room with furniture -------------------------------------------------------------------------------
def _indoor_camera(g: torch.Generator, s: float, size: Tuple[float, float, float]) -> Tuple[Tensor, float, Tensor]:
    """Camera position [3], yaw and rotation [3, 3] inside the room [0, Lx] x [0, Ly] x [0, Lz]."""
    Lx, Ly, Lz = size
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
    return cam, yaw, R


def _room_faces(size: Tuple[float, float, float]) -> List[Tensor]:
    """The six room faces with inward normals; slot 2a + (d_a > 0) is the face hit by rays going - / + along a."""
    Lx, Ly, Lz = size
    env = []
    for a in range(3):
        for upper in (0, 1):
            n = [0.0, 0.0, 0.0]
            n[a] = 1.0 if upper == 0 else -1.0  # inward normals
            c = [Lx / 2, Ly / 2, Lz / 2]
            c[a] = 0.0 if upper == 0 else size[a]
            env.append(geo_row(PLANE, c, (0, 0, 0), normal=n))
    return env


def _furniture(g: torch.Generator, s: float, cam: Tensor, yaw: float, size: Tuple[float, float, float],
               max_objects: Sequence[int]) -> List[Tensor]:
    """Boxes (some against a wall, some raised as shelves), cylinders and spheres on the floor, as geometry rows."""
    Lx, _, Lz = size
    forward = torch.tensor([-math.sin(yaw), 0.0, -math.cos(yaw)], dtype=torch.float64)
    rightward = torch.tensor([math.cos(yaw), 0.0, -math.sin(yaw)], dtype=torch.float64)

    def spot() -> Tuple[float, float]:
        """A floor position: half the time in front of the camera (so furniture is seen), else anywhere."""
        if torch.rand(1, generator=g) < 0.5:
            q = cam + forward * float(_u(g, 0.8, 4.0)) * s + rightward * float(_u(g, -1.5, 1.5)) * s
            return float(q[0].clamp(0, Lx)), float(q[2].clamp(0, Lz))
        return float(_u(g, 0, Lx)), float(_u(g, 0, Lz))

    nb, nc, ns = max_objects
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
        objects.append(geo_row(BOX, (x, y0 + hy, z), (hx, hy, hz), yaw=box_yaw))
    for _ in range(_ui(g, 0, nc)):
        r, hh = float(_u(g, 0.05, 0.4)) * s, float(_u(g, 0.15, 1.0)) * s
        x, z = spot()
        objects.append(geo_row(CYL, (x, hh, z), (r, hh, r)))
    for _ in range(_ui(g, 0, ns)):
        r = float(_u(g, 0.1, 0.5)) * s
        y = r + (0.0 if torch.rand(1, generator=g) < 0.6 else float(_u(g, 0.0, 1.2)) * s)
        x, z = spot()
        objects.append(geo_row(SPHERE, (x, y, z), (r, r, r)))
    return objects


def _indoor_lights(g: torch.Generator, s: float, size: Tuple[float, float, float]) -> Tensor:
    """1-3 point lights near the ceiling, strongest first (it casts the shadows), and half the time an unshadowed
    directional fill light (a window) in row 3; [4, 8] as in :mod:`.slots`."""
    Lx, Ly, Lz = size
    n_lights = _ui(g, 1, 3)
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
    return lights


def _sample_indoor(g: torch.Generator, s: float, max_objects: Sequence[int]) -> Dict[str, Tensor]:
    Lx, Lz = float(_u(g, 2.5, 8.0)) * s, float(_u(g, 2.5, 8.0)) * s
    Ly = float(_u(g, 2.3, 3.2)) * s
    size = (Lx, Ly, Lz)
    cam, yaw, R = _indoor_camera(g, s, size)
    env = _room_faces(size)
    objects = [o for o in _furniture(g, s, cam, yaw, size, max_objects) if _clear_of(cam, o, 0.25 * s)]
    mats_env = _materials(g, 6, value=(0.2, 0.95), freq=(0.3, 3.0), shiny_p=0.1)
    geo, mats = _pack(env, objects, mats_env, g, max_objects)
    lights = _indoor_lights(g, s, size)
    ambient = float(_u(g, 0.05, 0.35)) * torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64) \
        * _u(g, 0.9, 1.1, 3)
    return {"cam": cam, "R": R, "geo": geo, "mats": mats, "lights": lights, "ambient": ambient,
            "sky": torch.zeros(6, dtype=torch.float64)}


_DOORWAY_SALT = 0x0D00_0000_0000  # the doorway generator's seed offset (any constant apart from the image seeds)


def _doorway(g: torch.Generator, scene: Dict[str, Tensor], s: float, max_objects: Sequence[int], p: float) -> None:
    """With probability ``p``, open one wall of the room in ``scene`` onto a space 1.5-6 m (times the scale) deeper.

    Real indoor frames often look through a door or an open-plan gap at depth far beyond the nearest surfaces;
    closed rooms never show that, and a model trained on them pulls such regions in. The wall (the one the camera
    faces, 70% of the time) moves back by the new space's depth and is replaced at its old place by a partition
    of up to three thin boxes (left, right, lintel) around an opening 0.8 m wide to most of the wall, 1.9 m high to
    the ceiling. The room keeps spanning [0, size] on each axis (the renderer's convention), so moving the lower
    wall shifts the camera, furniture and lights instead. The partition takes the first box slots (furniture
    boxes beyond the slot count are dropped). Edits ``scene`` in place.
    """
    if float(torch.rand(1, generator=g)) >= p:
        return
    geo, cam, lights = scene["geo"], scene["cam"], scene["lights"]
    size = [float(geo[1, 1]), float(geo[3, 2]), float(geo[5, 3])]  # the upper faces' centres hold the size
    forward = scene["R"][:, 2]  # the camera's optical axis in the world
    if float(torch.rand(1, generator=g)) < 0.7:
        a = 0 if abs(float(forward[0])) > abs(float(forward[2])) else 2
        upper = float(forward[a]) > 0
    else:
        a, upper = (0, 2)[_ui(g, 0, 1)], bool(_ui(g, 0, 1))
    b = 2 - a  # the other horizontal axis: along the partition
    depth = float(_u(g, 1.5, 6.0)) * s
    wall = size[a] if upper else depth  # where the partition stands after the move
    if not upper:  # the room must keep its lower corner at 0: move everything inside it by `depth`
        cam[a] += depth
        geo[6:, 1 + a] += depth * (geo[6:, 11] > 0)
        lights[lights[:, 0] == 1, 1 + a] += depth
    size[a] += depth
    Lb, Ly = size[b], size[1]
    width = float(_u(g, 0.8 * s, max(0.8 * s, 0.8 * Lb)))
    centre = float(_u(g, width / 2, max(width / 2, Lb - width / 2)))
    top = float(_u(g, 1.9 * s, Ly + 0.5 * s))  # above the ceiling: an opening of the room's full height
    half_t = float(_u(g, 0.04, 0.12)) * s
    pieces = []  # (start, end) along b, (bottom, top) in y
    if centre - width / 2 > 0.05 * s:
        pieces.append(((0.0, centre - width / 2), (0.0, Ly)))
    if centre + width / 2 < Lb - 0.05 * s:
        pieces.append(((centre + width / 2, Lb), (0.0, Ly)))
    if top < Ly - 0.05 * s:
        pieces.append(((centre - width / 2, centre + width / 2), (top, Ly)))
    rows = []
    for (b0, b1), (y0, y1) in pieces:
        c, h = [0.0, (y0 + y1) / 2, 0.0], [half_t, (y1 - y0) / 2, half_t]
        c[a], c[b], h[b] = wall, (b0 + b1) / 2, (b1 - b0) / 2
        rows.append(geo_row(BOX, c, h))
    # the environment's six faces for the new size, then the partition in the first box slots
    geo[:6] = torch.stack(_room_faces(tuple(size)))
    boxes = [geo[i] for i in range(6, 6 + max_objects[0]) if geo[i, 11] > 0]
    kept = (rows + boxes)[:max_objects[0]]
    inactive = geo_row(BOX, (0, -1e3, 0), (1e-3, 1e-3, 1e-3), active=0.0)
    geo[6:6 + max_objects[0]] = torch.stack(kept + [inactive] * (max_objects[0] - len(kept)))


# ---- outdoor: a street -------------------------------------------------------------------------------------------
def _street_objects(g: torch.Generator, s: float, road: float, ahead: float,
                    max_objects: Sequence[int]) -> List[Tensor]:
    """Building frontages along both sides, two-box cars on the road, trees and poles on the pavements."""
    nb, nc, ns = max_objects
    objects = []
    n_cars = min(_ui(g, 0, 4), nb // 3)
    for side in (-1.0, 1.0):  # building frontages along both sides of the street
        z = float(_u(g, -15, 5)) * s
        setback = road + float(_u(g, 1.5, 5.0)) * s
        while z < 90 * s and len(objects) < nb - 2 * n_cars:
            hz, hx, hy = float(_u(g, 3, 12)) * s, float(_u(g, 3, 10)) * s, float(_u(g, 2.5, 12)) * s
            if torch.rand(1, generator=g) < 0.85:
                objects.append(geo_row(BOX, (side * (setback + hx + float(_u(g, 0, 2)) * s), hy, ahead * (z + hz)),
                                       (hx, hy, hz), yaw=float(_u(g, -0.05, 0.05))))
            z += 2 * hz + float(_u(g, 0, 6)) * s
    for _ in range(n_cars):  # a car is a body box and a cabin box
        k = float(_u(g, 0.85, 1.3))
        x, z = float(_u(g, -road + 1.0, road - 1.0)), ahead * float(_u(g, 4, 50)) * s
        yaw_c = float(_u(g, -0.15, 0.15)) + (math.pi / 2 if torch.rand(1, generator=g) < 0.1 else 0.0)
        objects.append(geo_row(BOX, (x, 0.25 + 0.45 * k, z), (0.9 * k, 0.45 * k, 2.2 * k), yaw=yaw_c))
        objects.append(geo_row(BOX, (x, 0.25 + 1.2 * k, z), (0.8 * k, 0.3 * k, 1.2 * k), yaw=yaw_c))
    n_trees = _ui(g, 0, min(nc, ns))
    for i in range(_ui(g, 0, nc)):
        side = 1.0 if torch.rand(1, generator=g) < 0.5 else -1.0
        x, z = side * (road + float(_u(g, 0.3, 2.0)) * s), ahead * float(_u(g, 2, 60)) * s
        if i < n_trees:  # a tree is a trunk cylinder and a crown sphere
            r, hh = float(_u(g, 0.1, 0.3)) * s, float(_u(g, 1.0, 2.0)) * s
            crown = float(_u(g, 1.0, 2.5)) * s
            objects.append(geo_row(CYL, (x, hh, z), (r, hh, r)))
            objects.append(geo_row(SPHERE, (x, 2 * hh + 0.7 * crown, z), (crown, crown, crown)))
        else:  # pole
            r, hh = float(_u(g, 0.05, 0.2)) * s, float(_u(g, 1.5, 4.5)) * s
            objects.append(geo_row(CYL, (x, hh, z), (r, hh, r)))
    return objects


def _sample_outdoor(g: torch.Generator, s: float, max_objects: Sequence[int]) -> Dict[str, Tensor]:
    road = float(_u(g, 3.0, 8.0)) * s  # half width of the street
    cam = torch.tensor([float(_u(g, -0.6, 0.6)) * road, float(_u(g, 1.4, 2.2)) * s, 0.0], dtype=torch.float64)
    yaw = float(_u(g, -0.35, 0.35)) + (math.pi if torch.rand(1, generator=g) < 0.5 else 0.0)
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    R = _rot(yaw, math.radians(float(_u(g, -8, 5))), math.radians(float(_u(g, -2, 2))))
    bg_r, bg_h = float(_u(g, 80, 200)) * s, float(_u(g, 8, 40)) * s
    env = [geo_row(PLANE, (0, 0, 0), (0, 0, 0), normal=(0, 1, 0)),
           geo_row(INNER_CYL, (float(cam[0]), bg_h / 2, 0.0), (bg_r, bg_h / 2, bg_r))]
    ahead = -1.0 if abs(yaw) < math.pi / 2 else 1.0  # the camera looks along -z (yaw ~ 0) or +z (yaw ~ pi)
    objects = [o for o in _street_objects(g, s, road, ahead, max_objects) if _clear_of(cam, o, 1.0 * s)]
    mats_env = torch.cat([_materials(g, 1, value=(0.15, 0.5), sat=(0, 0.2), freq=(0.5, 3.0), shiny_p=0.0),
                          _materials(g, 1, value=(0.2, 0.7), freq=(0.02, 0.2), shiny_p=0.0)])
    mats_env[:, 0] = torch.tensor([3.0, 3.0]) if torch.rand(1, generator=g) < 0.7 else mats_env[:, 0]
    geo, mats = _pack(env, objects, mats_env, g, max_objects, freq=(0.3, 4.0), shiny_p=0.2)
    lights = torch.zeros(4, 8, dtype=torch.float64)
    el, az = math.radians(float(_u(g, 15, 75))), float(_u(g, -math.pi, math.pi))
    lights[0, 0] = 2  # the sun
    lights[0, 1:4] = -torch.tensor([math.cos(el) * math.cos(az), math.sin(el), math.cos(el) * math.sin(az)])
    lights[0, 4:7] = float(_u(g, 0.8, 1.6)) * torch.tensor([1.0, 0.97, 0.9])
    sky_top = hsv_to_rgb(_u(g, 0.55, 0.65), _u(g, 0.2, 0.7), _u(g, 0.6, 1.0))[0]
    sky_bottom = (sky_top + _u(g, 0.2, 0.5)).clamp(0, 1)
    ambient = float(_u(g, 0.2, 0.5)) * (0.5 + 0.5 * sky_top)
    return {"cam": cam, "R": R, "geo": geo, "mats": mats, "lights": lights, "ambient": ambient,
            "sky": torch.cat([sky_top, sky_bottom])}
