"""Point samplers and camera helpers: exact counts, patterns, consistency with the depth map and pixel convention."""
from __future__ import annotations

import math

import pytest
import torch

from pointfusion.data import (SyntheticScenes, backproject, collate, depth_to_points, lidar_points, make_intrinsics,
                              pad_points, pixel_index, points_to_depth, project, resize_intrinsics, sample_points,
                              sfm_points, uniform_points)


@pytest.fixture(scope="module")
def frames():
    return SyntheticScenes("indoor", (60, 80)).render([0, 1, 2, 3])


@pytest.fixture(scope="module")
def street():
    return SyntheticScenes("outdoor", (64, 200), holes=False).render([0, 1])


def _lookup(depth: torch.Tensor, K: torch.Tensor, pts: torch.Tensor):
    """Pixel of each point and the depth map's value there."""
    uv, z = project(pts, K)
    pix = pixel_index(uv)
    return pix, z, depth[pix[:, 1], pix[:, 0]]


# ---- camera helpers -------------------------------------------------------------------------------------------
def test_project_backproject_round_trip_with_skew():
    K = torch.tensor([[500.0, 2.0, 300.2], [0.0, 480.0, 200.7], [0.0, 0.0, 1.0]], dtype=torch.float64)
    pts = torch.tensor([[0.3, -0.2, 2.0], [-1.0, 0.5, 7.5]], dtype=torch.float64)
    uv, z = project(pts, K)
    torch.testing.assert_close(backproject(uv[:, 0], uv[:, 1], z, K), pts)
    Kb = K.expand(3, 3, 3)
    uvb, _ = project(pts.expand(3, 2, 3), Kb)
    torch.testing.assert_close(uvb[1], uv)


def test_pixel_convention_integer_centres():
    # pixel centres at integer coordinates: u in [-0.5, 0.5) is pixel 0
    uv = torch.tensor([[-0.5, 0.0], [0.49, 0.0], [0.5, 0.0], [3.0, 2.5]])
    assert pixel_index(uv).tolist() == [[0, 0], [0, 0], [1, 0], [3, 3]]
    K = make_intrinsics(100.0, 100.0, 10.0, 5.0)
    # the principal point is the centre of pixel (10, 5): the optical axis lands there
    assert pixel_index(project(torch.tensor([[0.0, 0.0, 3.0]]), K)[0]).tolist() == [[10, 5]]
    # resizing by 2 keeps the pixel grid aligned: (cx + 0.5) * s - 0.5
    assert resize_intrinsics(K, 0.5)[0, 2] == pytest.approx(4.75)


def test_depth_to_points_and_back():
    depth = torch.zeros(5, 7)
    depth[1, 2], depth[4, 6], depth[0, 0] = 2.0, 3.5, float("nan")
    K = make_intrinsics(20.0, 21.0, 3.0, 2.0)
    pts = depth_to_points(depth, K)
    assert pts.shape == (2, 3)
    torch.testing.assert_close(points_to_depth(pts, K, (5, 7)), torch.nan_to_num(depth, nan=0.0))
    # the nearest point wins a pixel; points behind the camera are dropped
    both = torch.cat([pts, pts[:1] * 2, -pts[1:]])
    torch.testing.assert_close(points_to_depth(both, K, (5, 7)), torch.nan_to_num(depth, nan=0.0))
    batched = points_to_depth(pts.expand(2, 2, 3), K.expand(2, 3, 3), (5, 7), lengths=torch.tensor([2, 1]))
    assert batched.shape == (2, 1, 5, 7) and int((batched[1] > 0).sum()) == 1


# ---- uniform ------------------------------------------------------------------------------------------------
def test_uniform_exact_counts_and_consistency(frames):
    d, K = frames["depth"], frames["intrinsics"]
    g = torch.Generator().manual_seed(0)
    pts, lengths = uniform_points(d, K, 200, generator=g)
    assert pts.shape == (4, 200, 3) and lengths.tolist() == [200] * 4
    for b in range(4):
        pix, z, dz = _lookup(d[b, 0], K[b], pts[b])
        torch.testing.assert_close(z, dz)  # on pixel centres, z = the depth value
        assert (dz > 0).all()
        assert len({tuple(p) for p in pix.tolist()}) == 200  # without replacement
    single = uniform_points(d[0, 0], K[0], 50, generator=g)
    assert single.shape == (50, 3)
    assert uniform_points(d[0], K[0], 0).shape == (0, 3)
    # fewer valid pixels than asked: all of them, and the padded width stays n
    sparse = torch.zeros(1, 1, 10, 10)
    sparse[0, 0, 2, 3], sparse[0, 0, 7, 1] = 1.0, 2.0
    p, l = uniform_points(sparse, K[0], 5)
    assert p.shape == (1, 5, 3) and l.tolist() == [2] and (p[0, 2:] == 0).all()
    p, l = uniform_points(sparse, K[0], 500)  # more than there are pixels
    assert p.shape == (1, 500, 3) and l.tolist() == [2]


def test_uniform_is_uniform_and_reproducible():
    depth = torch.ones(1, 1, 20, 20)
    K = make_intrinsics(10.0, 10.0, 9.5, 9.5)
    g = torch.Generator().manual_seed(1)
    counts = torch.zeros(20, 20)
    for _ in range(200):
        pix, _, _ = _lookup(depth[0, 0], K, uniform_points(depth[0], K, 40, generator=g))
        counts[pix[:, 1], pix[:, 0]] += 1
    quads = torch.stack([counts[:10, :10].sum(), counts[:10, 10:].sum(), counts[10:, :10].sum(),
                         counts[10:, 10:].sum()])
    assert float((quads / quads.mean() - 1).abs().max()) < 0.05
    a = uniform_points(depth[0], K, 30, generator=torch.Generator().manual_seed(5))
    b = uniform_points(depth[0], K, 30, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b)
    masked = uniform_points(depth[0], K, 400, mask=torch.arange(400).reshape(1, 20, 20) < 100)
    assert masked.shape == (100, 3)


# ---- SfM-like -----------------------------------------------------------------------------------------------
def _gradient(rgb: torch.Tensor) -> torch.Tensor:
    grey = rgb.mean(0)
    gx = torch.zeros_like(grey)
    gy = torch.zeros_like(grey)
    gx[:, 1:-1] = grey[:, 2:] - grey[:, :-2]
    gy[1:-1] = grey[2:] - grey[:-2]
    return torch.sqrt(gx ** 2 + gy ** 2)


def test_sfm_concentrates_on_texture_and_is_uneven(frames):
    rgb, d, K = frames["rgb"], frames["depth"], frames["intrinsics"]
    g = torch.Generator().manual_seed(2)
    sfm, sl = sfm_points(rgb, d, K, 150, depth_noise=0.0, outlier_ratio=0.0, generator=g)
    uni, ul = uniform_points(d, K, 150, generator=g)
    assert (sl <= 150).all() and (sl > 50).all()
    ratio, spread = [], []
    for b in range(4):
        grad = _gradient(rgb[b])
        ps, _, zs = _lookup(d[b, 0], K[b], sfm[b, :sl[b]])
        pu, _, _ = _lookup(d[b, 0], K[b], uni[b])
        assert (zs > 0).all()  # only valid pixels
        ratio.append(float(grad[ps[:, 1], ps[:, 0]].mean() / grad[pu[:, 1], pu[:, 0]].mean()))
        # unevenness: occupancy of a 6x8 grid of cells (uniform points occupy far more of them)
        cells = lambda p: len({(int(v) * 6 // 60, int(u) * 8 // 80) for u, v in p.tolist()})  # noqa: E731
        spread.append(cells(ps) / cells(pu))
    assert sum(ratio) / 4 > 2.0, ratio
    assert sum(spread) / 4 < 0.85, spread


def test_sfm_noise_and_outliers(frames):
    rgb, d, K = frames["rgb"][0], frames["depth"][0], frames["intrinsics"][0]
    clean = sfm_points(rgb, d, K, 300, depth_noise=0.0, outlier_ratio=0.0, generator=torch.Generator().manual_seed(3))
    _, z, dz = _lookup(d[0], K, clean)
    torch.testing.assert_close(z, dz)
    noisy = sfm_points(rgb, d, K, 300, depth_noise=0.05, outlier_ratio=0.1,
                       generator=torch.Generator().manual_seed(3))
    pix, z, dz = _lookup(d[0], K, noisy)
    rel = torch.log(z / dz)
    outliers = rel.abs() > math.log(1.2)
    assert 0.03 < float(outliers.float().mean()) < 0.25
    assert 0.03 < float(rel[~outliers].std()) < 0.07  # proportional to depth: 5 % in log space
    # noise moves points along their rays: they still project to the sampled pixel
    assert (dz > 0).all()


# ---- LiDAR --------------------------------------------------------------------------------------------------
def test_lidar_points_lie_on_beam_elevations(street):
    d, K = street["depth"], street["intrinsics"]
    fov, beams = (-15.0, 15.0), 16
    pts, lengths = lidar_points(d, K, beams=beams, vertical_fov=fov, azimuth_step=0.4)
    elev = torch.linspace(math.radians(fov[1]), math.radians(fov[0]), beams)
    for b in range(2):
        p = pts[b, :lengths[b]]
        pix, z, dz = _lookup(d[b, 0], K[b], p)
        torch.testing.assert_close(z, dz)
        assert len({tuple(x) for x in pix.tolist()}) == len(p)  # one point per pixel
        # the ray through the point's pixel centre is within half a pixel of one beam's elevation
        e = torch.atan2(-p[:, 1], p[:, [0, 2]].norm(dim=-1))
        gap, beam = (e[:, None] - elev[None]).abs().min(1)
        assert float(gap.max()) < 0.75 / float(K[b, 1, 1])
        seen = beam.unique()
        # every beam inside the vertical field of view of the image shows up
        vfov = math.atan(K[b, 1, 2] / K[b, 1, 1]), math.atan((d.shape[-2] - 1 - K[b, 1, 2]) / K[b, 1, 1])
        expected = ((elev < vfov[0] - 0.01) & (elev > -vfov[1] + 0.01)).sum()
        assert len(seen) >= int(expected) - 1 and len(seen) <= beams
    # azimuth steps: consecutive returns of a beam are one step apart (coarse steps, so that rounding to pixel
    # centres matters little)
    pts, lengths = lidar_points(d, K, beams=1, vertical_fov=(-3.0, -3.0), azimuth_step=2.0)
    for b in range(2):
        p = pts[b, :lengths[b]]
        steps = torch.atan2(p[:, 0], p[:, 2]).sort().values.diff()
        assert len(p) > 10 and float(steps.median()) == pytest.approx(math.radians(2.0), rel=0.15)


def test_lidar_rows_move_with_pitch_and_beams_count(street):
    d, K = street["depth"][:1], street["intrinsics"][:1]
    flat, _ = lidar_points(d, K, beams=8, vertical_fov=(-10, 0))
    up, _ = lidar_points(d, K, beams=8, vertical_fov=(-10, 0), pitch=5.0)
    v_flat = project(flat[0], K[0])[0][:, 1]
    v_up = project(up[0], K[0])[0][:, 1]
    assert float(v_up.mean()) < float(v_flat.mean())  # looking up puts the scan lines higher in the image
    many, ml = lidar_points(d, K, beams=64)
    few, fl = lidar_points(d, K, beams=16, vertical_fov=(-24.8, 2.0))
    assert int(ml[0]) > int(fl[0])
    thin, tl = lidar_points(d, K, beams=64, dropout=0.5, generator=torch.Generator().manual_seed(0))
    assert 0.35 < int(tl[0]) / int(ml[0]) < 0.65
    single = lidar_points(d[0], K[0], beams=16)
    assert single.dim() == 2 and single.shape[1] == 3


def test_sample_points_dispatch(frames, street):
    rgb, d, K = frames["rgb"], frames["depth"], frames["intrinsics"]
    g = torch.Generator().manual_seed(4)
    assert sample_points("uniform", d, K, 10, generator=g)[0].shape == (4, 10, 3)
    assert sample_points("sfm", d[0], K[0], 10, rgb=rgb[0], generator=g).shape[0] <= 10
    full = sample_points("lidar", street["depth"], street["intrinsics"], beams=32)
    sub, sl = sample_points("lidar", street["depth"], street["intrinsics"], 100, beams=32, generator=g)
    assert sub.shape == (2, 100, 3) and sl.tolist() == [100, 100]
    # the subset is made of scan points (same pattern, fewer points)
    full_set = {tuple(x) for x in full[0][0, :full[1][0]].tolist()}
    assert all(tuple(x) in full_set for x in sub[0].tolist())
    with pytest.raises(ValueError, match="pattern must be one of"):
        sample_points("grid", d, K, 10)
    with pytest.raises(ValueError, match="needs n and rgb"):
        sample_points("sfm", d, K, 10)
    with pytest.raises(ValueError, match=r"depth must be \[H, W\]"):
        uniform_points(torch.ones(2, 2, 3, 3), K[0], 3)


def test_pad_points_and_collate():
    a, b = torch.rand(3, 3), torch.rand(5, 3)
    pts, lengths = pad_points([a, b])
    assert pts.shape == (2, 5, 3) and lengths.tolist() == [3, 5] and (pts[0, 3:] == 0).all()
    assert pad_points([a], n=8)[0].shape == (1, 8, 3)
    with pytest.raises(ValueError, match="more than n"):
        pad_points([b], n=4)
    batch = collate([{"rgb": torch.zeros(3, 4, 4), "points": a, "name": "x"},
                     {"rgb": torch.ones(3, 4, 4), "points": b, "name": "y"}])
    assert batch["rgb"].shape == (2, 3, 4, 4) and batch["lengths"].tolist() == [3, 5] and batch["name"] == ["x", "y"]
    with pytest.raises(ValueError, match="different shapes"):
        collate([{"rgb": torch.zeros(3, 4, 4)}, {"rgb": torch.zeros(3, 5, 4)}])


def test_old_data_scale_intrinsics_name_warns_and_still_works():
    import pointfusion.data as data

    K = torch.tensor([[10.0, 0, 4.5], [0, 10.0, 3.5], [0, 0, 1]])
    with pytest.warns(DeprecationWarning, match="pointfusion.data.resize_intrinsics"):
        old = data.scale_intrinsics(K, 0.5)
    torch.testing.assert_close(old, resize_intrinsics(K, 0.5))
