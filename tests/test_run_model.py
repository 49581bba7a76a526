"""pointfusion.inference.run_model: the model at its working resolution, the result back at the input's."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from tiny_model import REAL, tiny_checkpoint  # noqa: E402,F401

import pointfusion  # noqa: E402
from pointfusion import ops  # noqa: E402
from pointfusion.inference import (DEFAULT_MAX_SIDE, depth_confidence, run_model, upsample_depth,  # noqa: E402
                                   working_side, working_sides)
from pointfusion.models import PointFusion  # noqa: E402


def _frame(H=48, W=64, n=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(1, 3, H, W, generator=g)
    K = torch.tensor([[50.0, 0, (W - 1) / 2], [0, 50.0, (H - 1) / 2], [0, 0, 1]])
    uv = torch.rand(n, 2, generator=g) * torch.tensor([W - 1.0, H - 1.0])
    z = 1 + 3 * torch.rand(n, generator=g)
    pts = torch.stack([(uv[:, 0] - K[0, 2]) * z / 50, (uv[:, 1] - K[1, 2]) * z / 50, z], 1)
    return rgb, pts[None], K


def test_untrained_fill_model_gives_the_full_resolution_fill():
    # the residual heads start at zero, so the correction is 0 and the result is the fill at the input's size,
    # not the fill of the working resolution upsampled
    torch.manual_seed(0)
    model = PointFusion(width=0.125).eval()
    rgb, pts, K = _frame()
    out = run_model(model, rgb, pts, K, max_side=32)
    fill = ops.densify(pts, K, (48, 64), sectors=model.config.fill_sectors).depth
    assert out["depth"].shape == out["confidence"].shape == (1, 1, 48, 64)
    torch.testing.assert_close(out["depth"], fill, rtol=1e-5, atol=0)
    torch.testing.assert_close(out["fill"], fill)


def test_paper_model_depth_is_upsampled_from_the_working_resolution():
    torch.manual_seed(0)
    model = PointFusion.paper(width=0.125).eval()
    rgb, pts, K = _frame()
    out = run_model(model, rgb, pts, K, max_side=32)
    lo = torch.nn.functional.interpolate(rgb, size=(24, 32), mode="area")
    K_lo = K.clone()
    K_lo[0] *= 0.5
    K_lo[1] *= 0.5
    K_lo[0, 2] = (K[0, 2] + 0.5) * 0.5 - 0.5
    K_lo[1, 2] = (K[1, 2] + 0.5) * 0.5 - 0.5
    K_lo[2, 2] = 1
    ref = model(lo, pts, K_lo[None])
    want = upsample_depth(ref["depth"][0, 0], lo[0], rgb[0])
    torch.testing.assert_close(out["depth"][0, 0], want, rtol=1e-4, atol=1e-5)
    dist = ops.densify(pts, K, (48, 64)).distance
    torch.testing.assert_close(out["confidence"], depth_confidence(want[None, None], dist, torch.tensor([40])))
    assert "fill" not in out


def test_small_images_and_full_size_run_as_they_are():
    torch.manual_seed(0)
    model = PointFusion(width=0.125).eval()
    rgb, pts, K = _frame()
    direct = model(rgb, pts, K[None])["depth"]
    for side in (64, 100, None, 0):
        torch.testing.assert_close(run_model(model, rgb, pts, K, max_side=side)["depth"], direct)


def test_samples_without_points_fall_back_to_the_depth():
    torch.manual_seed(0)
    model = PointFusion(width=0.125).eval()
    rgb, pts, K = _frame()
    both = torch.cat([pts, pts])
    out = run_model(model, torch.cat([rgb, rgb]), both, K, max_side=32, lengths=torch.tensor([40, 0]))
    assert torch.isfinite(out["depth"]).all() and (out["depth"] > 0).all()
    fill = ops.densify(pts, K, (48, 64), sectors=model.config.fill_sectors).depth
    torch.testing.assert_close(out["depth"][:1], fill, rtol=1e-5, atol=0)


def test_confidence_is_low_at_edges_and_far_from_points():
    H, W = 40, 60
    depth = torch.full((1, 1, H, W), 2.0)
    depth[..., 30:] = 4.0                                         # an edge at column 30
    yy, xx = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    dist = ((xx - 10.0) ** 2 + (yy - 20.0) ** 2).sqrt()[None, None]  # one point at (10, 20)
    c = depth_confidence(depth, dist, torch.tensor([1]))
    assert c.shape == (1, 1, H, W) and bool(((c > 0) & (c <= 1)).all())
    flat = c[0, 0, :, :25]                                        # no spread: only the distance counts
    assert float(flat.max()) == float(c[0, 0, 20, 10]) > 0.7      # most confident at the point
    assert float(flat[20, 24]) < float(flat[20, 15]) < float(flat[20, 10])  # less confident farther from it
    assert float(c[0, 0, 20, 30]) < 0.05                          # on the edge
    assert float(c[0, 0, 20, 30]) < float(flat[0, 10])            # both 20 px from the point: the edge is less sure
    far = depth_confidence(depth, dist + 100, torch.tensor([1]))
    assert bool((far[..., 26:34] < c[..., 26:34]).all())            # farther from every point: less confident
    none = depth_confidence(depth, torch.full_like(dist, float("inf")), torch.tensor([0]))
    assert bool(torch.isfinite(none).all()) and bool((none <= c).all())
    at_points = depth_confidence(depth, torch.zeros_like(dist), torch.tensor([1]))  # flat, on a point everywhere
    assert float(at_points[0, 0, 20, 50]) < float(at_points[0, 0, 20, 5])  # 4 m against 2 m: the deeper less sure
    no_depth_term = depth_confidence(depth, torch.zeros_like(dist), torch.tensor([1]), depth_power=0)
    assert float(no_depth_term[0, 0, 20, 50]) == float(no_depth_term[0, 0, 20, 5])  # without the depth term: equal


def test_working_side_auto_and_errors():
    model = PointFusion(width=0.125)
    assert working_side(model, "auto") == DEFAULT_MAX_SIDE
    model.trained_image_size = (96, 128)
    assert working_side(model, "auto") == 128
    assert working_side(model, 200) == 200 and working_side(model, None) is None and working_side(model, 0) is None
    for bad in (3, -1, True, 2.5, "big", ("auto", 3)):
        with pytest.raises(ValueError, match=r"pointfusion.run_model: max_side must be 'auto', an integer >= 8, "
                                             r"None / 0 for full size, or a list of those, got "):
            working_sides(model, bad)
    for bad, what in (((), "max_side is an empty tuple"), ([("auto",)], "a list of sides cannot be nested")):
        with pytest.raises(ValueError, match=f"pointfusion.run_model: .*{what}"):
            working_sides(model, bad)
    with pytest.raises(ValueError, match="working_side takes one max_side, got the list"):
        working_side(model, ("auto", None))
    # one side per distinct working side, in order: "auto" is 128 here, 0 and None are both full size
    assert working_sides(model, "auto") == (128,)
    assert working_sides(model, [128, "auto", 0, None, 64]) == (128, None, 64)
    # on an image: sides at or above its longer side run it as it is
    assert working_sides(model, [128, "auto", 0, None, 64], (48, 100)) == (None, 64)


def test_several_sides_give_the_geometric_mean_of_their_runs():
    # the fill model's corrections are averaged in log depth; sides at or above the image's size run once; the
    # full-size run's correction fades out near the points too (in its own pixels)
    from pointfusion.inference import CORRECTION_FADE

    torch.manual_seed(0)
    model = PointFusion(width=0.125).eval()
    for net in model.nets:  # a nonzero correction
        torch.nn.init.normal_(net.refine[-1].weight, std=0.05)
    rgb, pts, K = _frame()
    dense = ops.densify(pts, K, (48, 64), sectors=model.config.fill_sectors)
    runs = {side: run_model(model, rgb, pts, K, max_side=side) for side in (32, 48, None)}
    assert not torch.allclose(runs[32]["depth"], runs[None]["depth"])
    fade = (dense.distance / CORRECTION_FADE).clamp(max=1)
    for sides, coarse in (((32, None), 32), ((32, 64, 100, None), 32), ([48, 0], 48)):
        out = run_model(model, rgb, pts, K, max_side=sides)
        full = dense.depth * torch.exp(fade * torch.log(runs[None]["depth"] / dense.depth))
        want = torch.stack([runs[coarse]["depth"].log(), full.log()]).mean(0).exp()
        torch.testing.assert_close(out["depth"], want)
        torch.testing.assert_close(out["fill"], runs[32]["fill"])
        torch.testing.assert_close(out["confidence"], depth_confidence(want, dense.distance, torch.tensor([40])))
    torch.testing.assert_close(run_model(model, rgb, pts, K, max_side=(32, 32))["depth"], runs[32]["depth"])


@REAL
def test_load_model_records_the_training_image_size(tiny_checkpoint):
    model = pointfusion.load_model(tiny_checkpoint, device="cpu")
    assert model.trained_image_size == (32, 40)
    assert working_side(model, "auto") == 40


@REAL
def test_cli_max_side_values(tiny_checkpoint, tmp_path, capsys):
    from pointfusion.cli import main

    for bad in ("3", "-2", "abc"):
        with pytest.raises(SystemExit) as e:
            main(["eval", "--data", "synthetic", "--samples", "1", "--max-side", bad, "--out", str(tmp_path)])
        assert e.value.code == 2
        assert f"argument --max-side: '{bad}': expected 'auto', 0 or 'full' (full size), an integer >= 8, or a " \
            "comma-separated list" in capsys.readouterr().err


def test_cli_max_side_lists():
    from pointfusion.cli_args import _max_side_arg

    assert _max_side_arg("auto") == "auto" and _max_side_arg("0") == 0 and _max_side_arg("full") == 0
    assert _max_side_arg("96") == 96
    assert _max_side_arg("auto,full") == ("auto", 0) and _max_side_arg("auto, 256,0") == ("auto", 256, 0)


def test_the_correction_fades_out_at_the_points():
    from pointfusion.inference import CORRECTION_FADE

    torch.manual_seed(0)
    model = PointFusion(width=0.125).eval()
    with torch.no_grad():                                   # a non-zero correction (the heads start at zero)
        for net in model.nets:
            net.refine[-1].bias.fill_(0.1)
    H, W = 48, 64
    rgb = torch.rand(1, 3, H, W)
    K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    uv = torch.tensor([[10.0, 8.0], [50.0, 30.0], [30.0, 40.0]])   # on pixel centres
    z = torch.tensor([2.0, 3.0, 2.5])
    pts = torch.stack([(uv[:, 0] - 31.5) * z / 50, (uv[:, 1] - 23.5) * z / 50, z], 1)[None]
    out = run_model(model, rgb, pts, K, max_side=32)
    fill = ops.densify(pts, K, (H, W)).depth
    for (u, v), d in zip(uv.long().tolist(), z.tolist()):
        assert abs(float(out["depth"][0, 0, v, u]) - d) < 1e-4 * d      # on a point: the measurement
    far = ops.densify(pts, K, (H, W)).distance >= CORRECTION_FADE * 2  # 2 full pixels per working pixel
    assert bool((out["depth"][far] != fill[far]).any())               # away from them: corrected
