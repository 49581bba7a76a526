"""Augmentation keeps points, intrinsics and image content consistent: a point projects onto the same content."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from pointfusion.data import (Augmentation, SyntheticScenes, color_jitter, depth_to_points, hflip, pixel_index,
                              project, rotate, uniform_points, window_drop)

H, W = 48, 64
# anisotropic focal lengths and an off-centre principal point: the rotation must still be exact
K = torch.tensor([[60.0, 0.0, 30.3], [0.0, 75.0, 22.8], [0.0, 0.0, 1.0]])


def _coordinate_sample():
    """An image whose colour is its own pixel coordinate (linear, so bilinear resampling is exact)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    rgb = torch.stack([u / W, v / H, torch.full_like(u, 0.5)])
    depth = (1.0 + 0.02 * u)[None]
    inner = torch.zeros(H, W, dtype=torch.bool)
    inner[10:-10, 12:-12] = True
    points = depth_to_points(depth, K, inner)
    return {"rgb": rgb, "depth": depth, "valid": depth > 0, "intrinsics": K.clone(), "points": points}


def _bilinear(img: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """img [C, H, W] at continuous pixel coordinates uv [N, 2] -> [N, C]."""
    grid = torch.stack([2 * uv[:, 0] / (W - 1) - 1, 2 * uv[:, 1] / (H - 1) - 1], -1)[None, None]
    return F.grid_sample(img[None], grid, align_corners=True)[0, :, 0].T


def test_flip_is_exact():
    s = _coordinate_sample()
    out = hflip(s)
    assert float(out["intrinsics"][0, 2]) == pytest.approx(W - 1 - 30.3)
    uv0, _ = project(s["points"], K)
    uv1, z1 = project(out["points"], out["intrinsics"])
    torch.testing.assert_close(uv1[:, 0], (W - 1) - uv0[:, 0])
    pix = pixel_index(uv1)
    torch.testing.assert_close(out["depth"][0, pix[:, 1], pix[:, 0]], z1)
    # the flipped image shows at the point's new pixel what the original showed at its old pixel
    pix0 = pixel_index(uv0)
    torch.testing.assert_close(out["rgb"][:, pix[:, 1], pix[:, 0]], s["rgb"][:, pix0[:, 1], pix0[:, 0]])
    assert torch.equal(hflip(out)["rgb"], s["rgb"]) and torch.equal(hflip(out)["intrinsics"], K)


@pytest.mark.parametrize("angle", [5.0, -5.0, 20.0])
def test_rotation_is_exact_for_a_pinhole_camera(angle):
    s = _coordinate_sample()
    out = rotate(s, angle)
    assert torch.equal(out["intrinsics"], K)
    uv0, z0 = project(s["points"], K)
    uv1, z1 = project(out["points"], K)
    torch.testing.assert_close(z1, z0)  # a rotation about the optical axis keeps depths
    inside = (uv1[:, 0] > 1) & (uv1[:, 0] < W - 2) & (uv1[:, 1] > 1) & (uv1[:, 1] < H - 2)
    assert inside.float().mean() > 0.9
    # the rotated image at the rotated point holds the original coordinates of that point
    seen = _bilinear(out["rgb"], uv1[inside])
    torch.testing.assert_close(seen[:, 0] * W, uv0[inside, 0], atol=2e-3, rtol=0)
    torch.testing.assert_close(seen[:, 1] * H, uv0[inside, 1], atol=2e-3, rtol=0)
    # depth maps move with nearest neighbour: at most one column off the exact value (slope 0.02 m per column)
    pix = pixel_index(uv1[inside])
    assert float((out["depth"][0, pix[:, 1], pix[:, 0]] - z1[inside]).abs().max()) <= 0.02 + 1e-5
    assert out["valid"].dtype == torch.bool and not bool(out["valid"].all())  # corners came from outside
    assert bool((out["depth"][~out["valid"]] == 0).all())
    # positive angles turn the content counter-clockwise as displayed: a point right of centre moves up
    right = torch.tensor([[0.5, 0.0, 2.0]])
    moved = rotate({**s, "points": right}, abs(angle))["points"]
    assert float(project(moved, K)[0][0, 1]) < float(project(right, K)[0][0, 1])


def test_window_drop_image_and_points():
    s = _coordinate_sample()
    box = (5, 10, 20, 30)
    out = window_drop(s, box, fill=0.25, drop_points=True)
    assert bool((out["rgb"][:, 5:25, 10:40] == 0.25).all()) and torch.equal(out["rgb"][:, 30:], s["rgb"][:, 30:])
    assert torch.equal(out["depth"], s["depth"])  # supervision is left alone
    pix = pixel_index(project(out["points"], K)[0])
    inside = (pix[:, 1] >= 5) & (pix[:, 1] < 25) & (pix[:, 0] >= 10) & (pix[:, 0] < 40)
    assert not bool(inside.any()) and 0 < len(out["points"]) < len(s["points"])
    kept = window_drop(s, box)["points"]
    assert torch.equal(kept, s["points"])
    # batched: clouds are compacted and lengths updated
    pts = torch.stack([s["points"][:100], s["points"][100:200]])
    batch = {"rgb": s["rgb"].expand(2, 3, H, W), "intrinsics": K.expand(2, 3, 3), "points": pts,
             "lengths": torch.tensor([100, 60])}
    out = window_drop(batch, torch.tensor([box, (0, 0, 0, 0)]), drop_points=True)
    assert out["lengths"][1] == 60 and out["lengths"][0] < 100
    assert torch.equal(out["points"][1, :60], pts[1, :60]) and (out["points"][0, out["lengths"][0]:] == 0).all()


def test_color_jitter():
    rgb = torch.rand(2, 3, 8, 8)
    torch.testing.assert_close(color_jitter(rgb), rgb)
    torch.testing.assert_close(color_jitter(rgb * 0.5, brightness=2.0), (rgb * 1.0).clamp(0, 1), atol=1e-6, rtol=0)
    grey = color_jitter(rgb, saturation=0.0)
    assert float((grey - grey.mean(1, keepdim=True)).abs().max()) < 1e-6
    one = color_jitter(rgb[0], contrast=torch.tensor(0.0))
    assert float(one.std((1, 2)).max()) < 1e-6
    mid = rgb * 0.3 + 0.35  # stays inside [0, 1] under hue rotations, so two half turns are the identity
    torch.testing.assert_close(color_jitter(color_jitter(mid, hue=0.5), hue=0.5), mid, atol=1e-5, rtol=0)
    assert float((color_jitter(mid, hue=0.25) - mid).abs().max()) > 0.01
    per = color_jitter(rgb, brightness=torch.tensor([1.0, 0.5]))
    torch.testing.assert_close(per[0], rgb[0]) and torch.testing.assert_close(per[1], rgb[1] * 0.5)


@pytest.fixture(scope="module")
def frame():
    return SyntheticScenes("indoor", (60, 80)).render([3, 4])


def test_augmented_synthetic_frame_stays_consistent(frame):
    b = 0
    sample = {"rgb": frame["rgb"][b], "depth": frame["depth"][b], "intrinsics": frame["intrinsics"][b]}
    sample["points"] = uniform_points(sample["depth"], sample["intrinsics"], 300,
                                      generator=torch.Generator().manual_seed(0))
    pix0 = pixel_index(project(sample["points"], sample["intrinsics"])[0])
    geometric = Augmentation(flip_p=1.0, max_rotation=5.0, window_p=0.0, brightness=0.0, contrast=0.0,
                             saturation=0.0)
    out = geometric(sample, torch.Generator().manual_seed(1))
    uv, z = project(out["points"], out["intrinsics"])  # row i is still point i
    pix = pixel_index(uv)
    ok = (pix[:, 0] >= 0) & (pix[:, 0] < 80) & (pix[:, 1] >= 0) & (pix[:, 1] < 60)
    assert ok.float().mean() > 0.7  # the zoom that fills the rotated corners pushes up to ~20% of the area out
    d = out["depth"][0, pix[ok, 1], pix[ok, 0]]
    agree = (d - z[ok]).abs() <= 0.03 * z[ok]
    assert agree.float().mean() > 0.9  # all but points at depth edges (nearest resampling)
    # image content: the colour under each point is the same before and after (up to bilinear resampling)
    before = sample["rgb"][:, pix0[ok, 1], pix0[ok, 0]]
    after = out["rgb"][:, pix[ok, 1], pix[ok, 0]]
    assert float((after - before).abs().amax(0).median()) < 0.015
    # the full recipe, with a window drop that removes the points under it
    full = Augmentation(flip_p=1.0, window_p=1.0, window_size=(0.3, 0.5), drop_points=True)
    out = full(sample, torch.Generator().manual_seed(2))
    assert 0 < len(out["points"]) < 300
    uv, z = project(out["points"], out["intrinsics"])
    pix = pixel_index(uv)
    ok = (pix[:, 0] >= 0) & (pix[:, 0] < 80) & (pix[:, 1] >= 0) & (pix[:, 1] < 60)
    d = out["depth"][0, pix[ok, 1], pix[ok, 0]]
    assert ((d - z[ok]).abs() <= 0.03 * z[ok]).float().mean() > 0.9


def test_batched_augmentation_is_per_sample_and_reproducible(frame):
    batch = {"rgb": frame["rgb"], "depth": frame["depth"], "valid": frame["valid"], "intrinsics": frame["intrinsics"]}
    batch["points"], batch["lengths"] = uniform_points(frame["depth"], frame["intrinsics"], 100,
                                                       generator=torch.Generator().manual_seed(0))
    aug = Augmentation(window_p=0.0)
    a = aug(batch, torch.Generator().manual_seed(5))
    b = aug(batch, torch.Generator().manual_seed(5))
    assert all(torch.equal(a[k], b[k]) for k in ("rgb", "depth", "points", "intrinsics"))
    assert a["valid"].dtype == torch.bool and a["depth"].shape == frame["depth"].shape
    for i in range(2):  # each sample's points still project onto its own depth map
        uv, z = project(a["points"][i], a["intrinsics"][i])
        pix = pixel_index(uv)
        ok = (pix[:, 0] >= 0) & (pix[:, 0] < 80) & (pix[:, 1] >= 0) & (pix[:, 1] < 60)
        d = a["depth"][i, 0, pix[ok, 1], pix[ok, 0]]
        assert ((d - z[ok]).abs() <= 0.03 * z[ok]).float().mean() > 0.85
    with pytest.raises(ValueError, match="intrinsics"):
        aug({"rgb": frame["rgb"], "intrinsics": torch.eye(3)})
    with pytest.raises(ValueError, match="flip_p"):
        Augmentation(flip_p=2.0)


@pytest.mark.parametrize("angle", [-5.0, 2.0, 5.0])
def test_rotation_zoom_leaves_no_empty_corner(angle):
    """fill="zoom" (the training recipe): every output pixel reads inside the source image, so nothing is left
    black and unsupervised; the focal lengths grow by the zoom, the principal point stays; fill="zeros" keeps K and
    leaves black corners."""
    H, W = 60, 80
    K = torch.tensor([[70.0, 0, 41.0], [0, 68.0, 28.5], [0, 0, 1]])  # off-centre principal point, fx != fy
    sample = {"rgb": torch.ones(3, H, W), "depth": torch.full((1, H, W), 2.0), "intrinsics": K}
    zoomed = rotate(sample, angle, fill="zoom")
    assert float(zoomed["rgb"].min()) > 0.999 and bool((zoomed["depth"] == 2.0).all())
    s = float(zoomed["intrinsics"][0, 0] / K[0, 0])
    assert 1.0 < s < 1.25
    torch.testing.assert_close(zoomed["intrinsics"][:2, :2], K[:2, :2] * s)
    torch.testing.assert_close(zoomed["intrinsics"][:, 2], K[:, 2])
    plain = rotate(sample, angle)
    torch.testing.assert_close(plain["intrinsics"], K)
    assert float(plain["rgb"].min()) == 0.0 and bool((plain["depth"] == 0).any())
    with pytest.raises(ValueError, match="fill must be 'zeros' or 'zoom'"):
        rotate(sample, angle, fill="reflect")
