"""Depth metrics on hand-computed cases: definitions, masks/holes, clamping, aggregation, NYU/KITTI protocols."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pointfusion.metrics import METRIC_NAMES, MetricAccumulator, compute_metrics, kitti_metrics, nyu_metrics

# Three valid pixels: g = 1, 2, 4 and d = 1.1, 1.8, 5.0, plus a hole (g = 0) with a wild prediction.
G = [[1.0, 2.0], [4.0, 0.0]]
D = [[1.1, 1.8], [5.0, 123.0]]
# e = d - g = 0.1, -0.2, 1.0
HAND = {
    "mae": (0.1 + 0.2 + 1.0) / 3,
    "mse": (0.01 + 0.04 + 1.0) / 3,
    "rel": (0.1 / 1 + 0.2 / 2 + 1.0 / 4) / 3,
    "log10": (math.log10(1.1) + abs(math.log10(0.9)) + math.log10(1.25)) / 3,
    # max(d/g, g/d) = 1.1, 2/1.8 = 1.111, 5/4 = 1.25 exactly: not < 1.25, but < 1.25^2
    "delta1": 2 / 3, "delta2": 1.0, "delta3": 1.0,
    # 1/d - 1/g = 1/1.1 - 1 = -1/11, 1/1.8 - 1/2 = 1/18, 1/5 - 1/4 = -1/20
    "imae": (1 / 11 + 1 / 18 + 1 / 20) / 3,
    "imse": (1 / 121 + 1 / 324 + 1 / 400) / 3,
}
HAND["rmse"] = math.sqrt(HAND["mse"])
HAND["irmse"] = math.sqrt(HAND["imse"])


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_hand_three_pixels():
    out = compute_metrics(_t(D), _t(G))
    assert set(out) == set(METRIC_NAMES) | {"n_valid"}
    assert out["n_valid"].tolist() == [3]
    for k, v in HAND.items():
        assert out[k].shape == (1,)
        assert out[k].item() == pytest.approx(v, rel=1e-12), k


def test_non_strict_delta_counts_the_boundary():
    # Hu et al. use <=: the pixel with ratio exactly 1.25 now counts.
    assert compute_metrics(_t(D), _t(G), strict=False)["delta1"].item() == 1.0


def test_numpy_and_batched_inputs_agree():
    a = compute_metrics(np.array(D), np.array(G))
    b = compute_metrics(_t(D)[None, None].expand(3, 1, 2, 2), _t(G)[None, None].expand(3, 1, 2, 2))
    for k in METRIC_NAMES:
        assert b[k].shape == (3,)
        torch.testing.assert_close(b[k], a[k].expand(3))


def test_mask_nan_and_gt_min():
    g = _t([[1.0, 2.0], [4.0, float("nan")]])
    mask = torch.tensor([[True, True], [False, True]])
    out = compute_metrics(_t(D), g, mask)
    assert out["n_valid"].item() == 2  # (1, 0) masked out, NaN GT never valid
    assert out["mae"].item() == pytest.approx((0.1 + 0.2) / 2, rel=1e-12)
    # gt_min = 1.5: only g > 1.5 counts -> g = 2, 4.
    out = compute_metrics(_t(D), _t(G), gt_min=1.5)
    assert out["n_valid"].item() == 2 and out["mae"].item() == pytest.approx((0.2 + 1.0) / 2, rel=1e-12)


def test_prediction_clamped_to_min_depth():
    # d = 0 and d = -3 become 1e-3: |e| = 0.999 and 1.999, everything finite.
    out = compute_metrics(_t([[0.0, -3.0]]), _t([[1.0, 2.0]]))
    assert out["mae"].item() == pytest.approx((0.999 + 1.999) / 2, rel=1e-12)
    assert out["log10"].item() == pytest.approx((3 + math.log10(2000)) / 2, rel=1e-12)
    assert out["imae"].item() == pytest.approx((999 + 999.5) / 2, rel=1e-12)
    assert out["delta3"].item() == 0.0
    out = compute_metrics(_t([[0.0]]), _t([[1.0]]), min_depth=0.5)
    assert out["mae"].item() == pytest.approx(0.5)


def test_max_depth_caps_gt_and_clamps_pred():
    # g = 12 is beyond max_depth = 10: invalid. d = 15 on g = 8 is clamped to 10: |e| = 2.
    out = compute_metrics(_t([[15.0, 1.0]]), _t([[8.0, 12.0]]), max_depth=10.0)
    assert out["n_valid"].item() == 1 and out["mae"].item() == pytest.approx(2.0)


def test_empty_image_is_nan_and_skipped():
    pred = _t(D)[None, None].repeat(2, 1, 1, 1)
    gt = _t(G)[None, None].repeat(2, 1, 1, 1)
    gt[1] = 0
    out = compute_metrics(pred, gt)
    assert out["n_valid"].tolist() == [3, 0]
    assert all(math.isnan(out[k][1].item()) for k in METRIC_NAMES)
    acc = MetricAccumulator()
    acc.update(pred, gt)
    r = acc.mean_over_images()
    assert r["n_images"] == 1 and r["n_empty"] == 1
    assert r["rmse"] == pytest.approx(HAND["rmse"], rel=1e-12)
    assert math.isnan(MetricAccumulator().mean_over_images()["rmse"])
    assert math.isnan(MetricAccumulator().over_all_pixels()["rmse"])


def test_per_image_and_whole_set_aggregation_differ():
    # Image A: one valid pixel, g = 1, d = 2 (e = 1). Image B: two valid pixels, g = d = 1 (e = 0).
    # mean over images: RMSE = (1 + 0) / 2 = 0.5, MAE = 0.5, REL = 0.5;
    # over all pixels:  RMSE = sqrt((1 + 0 + 0) / 3) = 0.577, MAE = 1/3, REL = 1/3;
    # Hu et al.: sqrt(mean over images of per-image MSE) = sqrt((1 + 0) / 2) = 0.707.
    acc = MetricAccumulator()
    acc.update(_t([[2.0, 7.0]]), _t([[1.0, 0.0]]))  # A, as [H, W]
    acc.update(_t([[1.0, 1.0]]), _t([[1.0, 1.0]]))  # B, in a second batch
    res = acc.compute()
    per_image, pooled = res["mean_over_images"], res["over_all_pixels"]
    assert per_image["rmse"] == pytest.approx(0.5) and per_image["mae"] == pytest.approx(0.5)
    assert per_image["rel"] == pytest.approx(0.5)
    assert pooled["rmse"] == pytest.approx(math.sqrt(1 / 3)) and pooled["mae"] == pytest.approx(1 / 3)
    assert pooled["rel"] == pytest.approx(1 / 3)
    assert math.sqrt(per_image["mse"]) == pytest.approx(math.sqrt(0.5))
    assert per_image["n_images"] == 2 and pooled["n_valid"] == 3
    acc.reset()
    assert acc.over_all_pixels()["n_valid"] == 0


def test_accumulator_batches_equal_one_batch():
    torch.manual_seed(0)
    pred = torch.rand(5, 1, 6, 7) * 5 + 0.5
    gt = torch.rand(5, 1, 6, 7) * 5
    gt[gt < 1] = 0
    one, split = MetricAccumulator(), MetricAccumulator()
    one.update(pred, gt)
    split.update(pred[:2], gt[:2])
    split.update(pred[2:], gt[2:])
    for agg in ("mean_over_images", "over_all_pixels"):
        a, b = one.compute()[agg], split.compute()[agg]
        for k in METRIC_NAMES:
            assert a[k] == pytest.approx(b[k], rel=1e-12)


def test_nyu_metrics_protocol():
    # valid = g > 0, metres, strict delta, mean over images.
    out = nyu_metrics(np.array(D), np.array(G))
    for k, v in HAND.items():
        assert out[k] == pytest.approx(v, rel=1e-12), k
    two = nyu_metrics(torch.stack([_t([[2.0, 7.0]]), _t([[1.0, 1.0]])])[:, None],
                      torch.stack([_t([[1.0, 0.0]]), _t([[1.0, 1.0]])])[:, None])
    assert two["rmse"] == pytest.approx(0.5)  # the mean of per-image RMSEs, as sparse-to-dense


def test_kitti_metrics_units_and_validity():
    out = kitti_metrics(_t(D), _t(G))
    # RMSE/MAE in mm (m x 1000), iRMSE/iMAE in 1/km ((1/m) x 1000); the scale-free metrics unchanged.
    assert out["rmse"] == pytest.approx(1000 * HAND["rmse"], rel=1e-12)   # 591.6 mm
    assert out["mae"] == pytest.approx(1000 * HAND["mae"], rel=1e-12)     # 433.3 mm
    assert out["irmse"] == pytest.approx(1000 * HAND["irmse"], rel=1e-12)  # 67.9 1/km
    assert out["imae"] == pytest.approx(1000 * HAND["imae"], rel=1e-12)   # 65.5 1/km
    assert out["mse"] == pytest.approx(1e6 * HAND["mse"], rel=1e-12)
    assert out["rel"] == pytest.approx(HAND["rel"], rel=1e-12)
    assert out["delta1"] == pytest.approx(HAND["delta1"], rel=1e-12)
    # Devkit: any g > 0 is valid; Ma's variant (gt_min = 0.1 m) drops the 0.05 m pixel.
    g = _t([[1.0, 0.05]])
    d = _t([[1.5, 0.05]])
    assert kitti_metrics(d, g)["mae"] == pytest.approx(250.0)
    assert kitti_metrics(d, g, gt_min=0.1)["mae"] == pytest.approx(500.0)
    acc = MetricAccumulator.kitti()
    acc.update(_t(D), _t(G))
    assert acc.over_all_pixels()["rmse"] == pytest.approx(1000 * HAND["rmse"], rel=1e-12)


def test_raw_png_values_are_refused():
    png = (np.array(G) * 256).astype(np.uint16)
    with pytest.raises(ValueError, match=r"metrics\.kitti_metrics: gt must be floating-point .*png / 256\.0"):
        kitti_metrics(np.array(D), png)
    with pytest.raises(ValueError, match=r"metrics\.compute_metrics: gt must be floating-point depth"):
        compute_metrics(np.array(D), png)


def test_errors():
    with pytest.raises(ValueError, match=r"compute_metrics: pred and gt must have the same shape"):
        compute_metrics(torch.rand(2, 2), torch.rand(2, 3))
    with pytest.raises(ValueError, match=r"compute_metrics: pred must be \[B, 1, H, W\] or \[H, W\], got \[3, 2, 2\]"):
        compute_metrics(torch.rand(3, 2, 2), torch.rand(3, 2, 2))
    with pytest.raises(ValueError, match=r"compute_metrics: mask must be bool"):
        compute_metrics(torch.rand(2, 2), torch.rand(2, 2), torch.ones(2, 2))
    with pytest.raises(ValueError, match=r"compute_metrics: min_depth must be > 0"):
        compute_metrics(torch.rand(2, 2), torch.rand(2, 2), min_depth=0.0)
    with pytest.raises(ValueError, match=r"MetricAccumulator: units must be one of"):
        MetricAccumulator(units="mm")
    with pytest.raises(ValueError, match=r"compute_metrics: pred must be a torch tensor or numpy array, got list"):
        compute_metrics(D, G)
