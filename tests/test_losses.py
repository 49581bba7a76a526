"""Hu et al. losses, masked: hand-computed Sobel and loss values, holes, empty masks, Hu's unmasked formula,
multi-scale weights and GT downsampling, autocast, errors."""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from pointfusion import losses
from pointfusion.losses import (MultiScaleHuLoss, depth_loss, downsample_depth, gradient_loss, hu_loss,
                                multiscale_loss, normal_loss)


def _img(rows, dtype=torch.float64):
    return torch.tensor(rows, dtype=dtype)[None, None]


def _hu_reference(output, depth):
    """Hu et al.'s train.py loss, literally: plain means over all pixels, Sobel with zero padding, eps=0 cosine."""
    kx = torch.tensor([[1, 0, -1], [2, 0, -2], [1, 0, -1]], dtype=output.dtype)
    ky = torch.tensor([[1, 2, 1], [0, 0, 0], [-1, -2, -1]], dtype=output.dtype)
    w = torch.stack([kx, ky]).unsqueeze(1)
    og, dg = F.conv2d(output, w, padding=1), F.conv2d(depth, w, padding=1)
    ones = torch.ones_like(depth)
    o_n = torch.cat((-og[:, :1], -og[:, 1:], ones), 1)
    d_n = torch.cat((-dg[:, :1], -dg[:, 1:], ones), 1)
    cos = torch.nn.CosineSimilarity(dim=1, eps=0)
    l_depth = torch.log(torch.abs(output - depth) + 0.5).mean()
    l_dx = torch.log(torch.abs(og[:, :1] - dg[:, :1]) + 0.5).mean()
    l_dy = torch.log(torch.abs(og[:, 1:] - dg[:, 1:]) + 0.5).mean()
    l_normal = torch.abs(1 - cos(o_n, d_n)).mean()
    return l_depth, l_dx + l_dy, l_normal


# ---------------------------------------------------------------------------------------------------- Sobel, erosion

def test_sobel_hand_4x4_ramp():
    # d[i, j] = j + 1. Gx = sum_r w_r (d[i+r, j-1] - d[i+r, j+1]), w = (1, 2, 1), zero outside:
    # per row [0-2, 1-3, 2-4, 3-0] = [-2, -2, -2, 3]; x4 on interior rows (all three rows inside), x3 on the
    # top/bottom rows (one row of the window is padding).
    d = _img([[1, 2, 3, 4]] * 4)
    gx, gy = losses._sobel(d)
    assert gx[0, 0].tolist() == [[-6, -6, -6, 9], [-8, -8, -8, 12], [-8, -8, -8, 12], [-6, -6, -6, 9]]
    # Gy = sum_c w_c (d[i-1, j+c] - d[i+1, j+c]): 0 on interior rows (rows equal); row 0 = -(d[j-1]+2d[j]+d[j+1])
    # = -[0+2+2, 1+4+3, 2+6+4, 3+8+0] = -[4, 8, 12, 11]; row 3 = +[4, 8, 12, 11].
    assert gy[0, 0].tolist() == [[-4, -8, -12, -11], [0, 0, 0, 0], [0, 0, 0, 0], [4, 8, 12, 11]]


def test_gradient_loss_hand_4x4_against_zero_gt():
    # gt = 0 everywhere but valid (explicit mask): the loss is mean ln(|Gx(d)| + 0.5) + mean ln(|Gy(d)| + 0.5)
    # over all 16 pixels, with the tables of test_sobel_hand_4x4_ramp.
    d = _img([[1, 2, 3, 4]] * 4)
    g = torch.zeros_like(d)
    m = torch.ones_like(d, dtype=torch.bool)
    lx = (6 * math.log(6.5) + 2 * math.log(9.5) + 6 * math.log(8.5) + 2 * math.log(12.5)) / 16
    ly = (8 * math.log(0.5) + 2 * (math.log(4.5) + math.log(8.5) + math.log(12.5) + math.log(11.5))) / 16
    assert gradient_loss(d, g, m).item() == pytest.approx(lx + ly, rel=1e-12)


def test_erode_hole_in_the_middle_and_at_the_border():
    m = torch.ones(1, 1, 5, 5, dtype=torch.bool)
    m[0, 0, 2, 2] = False  # every pixel whose 3x3 window holds (2, 2) goes: rows 1-3 x cols 1-3
    e = losses._erode(m)[0, 0]
    expected = torch.ones(5, 5, dtype=torch.bool)
    expected[1:4, 1:4] = False
    assert torch.equal(e, expected)
    m = torch.ones(1, 1, 5, 5, dtype=torch.bool)
    m[0, 0, 0, 0] = False  # at the corner: outside the image is padding, not invalid -> only the 2x2 corner goes
    expected = torch.ones(5, 5, dtype=torch.bool)
    expected[:2, :2] = False
    assert torch.equal(losses._erode(m)[0, 0], expected)


def test_hand_case_interior_only():
    # 5x5, only the inner 3x3 valid: the eroded mask is the single pixel (2, 2), whose window is that 3x3.
    # pred = 1 + 0.25 j (a ramp), gt = 1.5 (flat).
    j = torch.arange(5, dtype=torch.float64)
    pred = (1 + 0.25 * j).expand(5, 5).clone()[None, None]
    gt = torch.full_like(pred, 1.5)
    mask = torch.zeros_like(pred, dtype=torch.bool)
    mask[..., 1:4, 1:4] = True
    # Depth term over the 9 valid pixels: |e| = |1.25-1.5|, |1.5-1.5|, |1.75-1.5| = .25, 0, .25 in each row.
    assert depth_loss(pred, gt, mask).item() == pytest.approx((2 * math.log(0.75) + math.log(0.5)) / 3, rel=1e-12)
    # At (2, 2): Gx(pred) = -8 * 0.25 = -2, Gy(pred) = 0, Gx(gt) = Gy(gt) = 0.
    assert gradient_loss(pred, gt, mask).item() == pytest.approx(math.log(2.5) + math.log(0.5), rel=1e-12)
    # n_pred = (2, 0, 1), n_gt = (0, 0, 1): cos = 1 / sqrt(5).
    assert normal_loss(pred, gt, mask).item() == pytest.approx(1 - 1 / math.sqrt(5), rel=1e-12)
    total = hu_loss(pred, gt, mask, lam=2.0, mu=3.0).item()
    assert total == pytest.approx(depth_loss(pred, gt, mask).item() + 2 * gradient_loss(pred, gt, mask).item()
                                  + 3 * normal_loss(pred, gt, mask).item(), rel=1e-12)


# ----------------------------------------------------------------------------- Hu's unmasked formula, full mask

def test_full_mask_equals_hu_unmasked_formula():
    pred = torch.rand(2, 1, 7, 9, dtype=torch.float64) * 5 + 0.5
    gt = torch.rand(2, 1, 7, 9, dtype=torch.float64) * 5 + 0.5
    l_depth, l_grad, l_normal = _hu_reference(pred, gt)
    full = torch.ones_like(gt, dtype=torch.bool)
    for mask in (None, full):  # None: gt > 0 everywhere here
        torch.testing.assert_close(depth_loss(pred, gt, mask), l_depth, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(gradient_loss(pred, gt, mask), l_grad, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(normal_loss(pred, gt, mask), l_normal, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(hu_loss(pred, gt, mask), l_depth + l_grad + l_normal, rtol=1e-12, atol=1e-12)


def test_full_mask_gradient_equals_hu():
    pred = (torch.rand(1, 1, 6, 5, dtype=torch.float64) + 1).requires_grad_()
    gt = torch.rand(1, 1, 6, 5, dtype=torch.float64) + 1
    g_ours, = torch.autograd.grad(hu_loss(pred, gt), pred)
    g_hu, = torch.autograd.grad(sum(_hu_reference(pred, gt)), pred)
    torch.testing.assert_close(g_ours, g_hu, rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------------------------------------------- holes, masks

@pytest.mark.parametrize("hole_value", [0.0, float("nan"), float("inf"), 1e6])
def test_hole_has_no_influence(hole_value):
    pred = (torch.rand(1, 1, 6, 6, dtype=torch.float64) + 1).requires_grad_()
    gt = torch.rand(1, 1, 6, 6, dtype=torch.float64) + 1
    mask = torch.ones_like(gt, dtype=torch.bool)
    mask[0, 0, 2, 3] = False
    ref = hu_loss(pred, gt, mask)
    gt2 = gt.clone()
    gt2[0, 0, 2, 3] = hole_value
    loss = hu_loss(pred, gt2, mask)
    torch.testing.assert_close(loss, ref, rtol=1e-12, atol=0)
    loss.backward()
    assert torch.isfinite(pred.grad).all()
    # pred at the hole enters no term: not the depth term (masked), not a Sobel window (eroded away).
    assert pred.grad[0, 0, 2, 3] == 0


def test_default_mask_is_positive_finite_gt():
    pred = torch.rand(1, 1, 5, 5, dtype=torch.float64) + 1
    gt = torch.rand(1, 1, 5, 5, dtype=torch.float64) + 1
    gt[0, 0, 0, 4] = 0
    gt[0, 0, 4, 0] = float("nan")
    gt[0, 0, 2, 2] = -1.0
    explicit = (gt > 0) & torch.isfinite(gt)
    torch.testing.assert_close(hu_loss(pred, gt), hu_loss(pred, gt, explicit), rtol=0, atol=0)
    # A given mask is ANDed with isfinite(gt): the NaN pixel never enters.
    assert torch.isfinite(hu_loss(pred, gt, torch.ones_like(explicit)))


def test_masked_mean_is_over_the_whole_batch():
    # Image 0: 1 valid pixel with |e| = 1; image 1: 3 valid pixels with |e| = 0 -> (ln 1.5 + 3 ln 0.5) / 4,
    # not the mean of per-image means (ln 1.5 + ln 0.5) / 2.
    pred = torch.ones(2, 1, 2, 2, dtype=torch.float64)
    gt = torch.zeros(2, 1, 2, 2, dtype=torch.float64)
    gt[0, 0, 0, 0] = 2.0
    gt[1, 0, 0, :] = 1.0
    gt[1, 0, 1, 0] = 1.0
    assert depth_loss(pred, gt).item() == pytest.approx((math.log(1.5) + 3 * math.log(0.5)) / 4, rel=1e-12)


def test_empty_mask_gives_zero_and_zero_gradient():
    pred = torch.rand(2, 1, 5, 6, requires_grad=True)
    gt = torch.zeros(2, 1, 5, 6)
    for fn in (depth_loss, gradient_loss, normal_loss, hu_loss):
        loss = fn(pred, gt)
        assert loss.item() == 0.0
        grad, = torch.autograd.grad(loss, pred)
        assert torch.equal(grad, torch.zeros_like(pred))
    loss = multiscale_loss([pred, pred[..., ::2, ::2]], gt, gammas=(1.0, 0.5))
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(pred.grad, torch.zeros_like(pred))


def test_checkerboard_mask_empties_only_the_sobel_terms():
    pred = torch.rand(1, 1, 6, 6, dtype=torch.float64) + 1
    gt = torch.rand(1, 1, 6, 6, dtype=torch.float64) + 1
    i, j = torch.meshgrid(torch.arange(6), torch.arange(6), indexing="ij")
    mask = ((i + j) % 2 == 0)[None, None]  # every 3x3 window holds an invalid pixel
    assert depth_loss(pred, gt, mask).item() != 0.0
    assert gradient_loss(pred, gt, mask).item() == 0.0
    assert normal_loss(pred, gt, mask).item() == 0.0


def test_gradients_finite_with_holes_and_perfect_prediction():
    gt = torch.rand(2, 1, 8, 8) * 4 + 0.5
    gt[gt < 1.0] = 0  # holes
    gt[0, 0, 3, 3] = float("nan")
    pred = torch.where(gt > 0, gt, torch.ones_like(gt)).nan_to_num(1.0).requires_grad_()  # |e| = 0 on valid pixels
    loss = hu_loss(pred, gt)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()


def test_gradcheck_hu_loss():
    pred = (torch.rand(1, 1, 4, 5, dtype=torch.float64) + 1).requires_grad_()
    gt = torch.rand(1, 1, 4, 5, dtype=torch.float64) + 2  # |e| > 0 everywhere: away from the kink of |.|
    mask = torch.ones_like(gt, dtype=torch.bool)
    mask[0, 0, 0, 0] = False
    assert torch.autograd.gradcheck(lambda p: hu_loss(p, gt, mask), (pred,))


def test_bf16_autocast_computes_in_float32():
    pred = torch.rand(2, 1, 8, 10) + 1
    gt = torch.rand(2, 1, 8, 10) + 1
    ref = hu_loss(pred, gt)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = hu_loss(pred, gt)
        loss_bf16_in = hu_loss(pred.bfloat16(), gt)
        ms = multiscale_loss([pred, pred[..., ::2, ::2]], gt, gammas=(1.0, 0.5))
    assert loss.dtype == torch.float32 and ms.dtype == torch.float32
    torch.testing.assert_close(loss, ref, rtol=0, atol=0)
    torch.testing.assert_close(loss_bf16_in, hu_loss(pred.bfloat16().float(), gt), rtol=0, atol=0)


# ------------------------------------------------------------------------------------------------------- multi-scale

def test_downsample_depth_hand_4x4_to_2x2():
    gt = _img([[1, 2, 0, 0],
               [3, 0, 0, 0],
               [4, 4, 8, 0],
               [4, 4, 0, 0]])
    d, m = downsample_depth(gt, size=(2, 2))
    # Blocks: {1, 2, 3} -> 2; none valid -> invalid (0); {4, 4, 4, 4} -> 4; {8} -> 8 (zeros never averaged in).
    assert d[0, 0].tolist() == [[2, 0], [4, 8]]
    assert m[0, 0].tolist() == [[True, False], [True, True]]


def test_downsample_depth_non_integer_ratio_and_identity():
    gt = torch.full((1, 1, 5, 7), 3.0)
    gt[0, 0, 0, 0] = 0
    d, m = downsample_depth(gt, size=(2, 3))
    assert m.all() and torch.allclose(d, torch.full_like(d, 3.0))  # a hole never pulls the average down
    d, m = downsample_depth(gt, size=(5, 7))
    assert torch.equal(d, gt) and torch.equal(m, gt > 0)


def test_downsample_depth_stride_alignment_by_hand():
    # 1 x 6 -> 1 x 3 at r = 2: coarse pixel i sits on fine pixel 2i, window {2i-1, 2i, 2i+1} (outside: not counted).
    gt = _img([[1, 2, 3, 0, 5, 6]])
    d, m = downsample_depth(gt, size=(1, 3), align="stride")
    torch.testing.assert_close(d[0, 0], _img([[1.5, 2.5, 5.5]])[0, 0])  # {1, 2}; {2, 3, hole}; {hole, 5, 6}
    assert m.all()
    d, _ = downsample_depth(gt, size=(1, 3))                         # area blocks {1,2} {3,0} {5,6}, half a pixel off
    torch.testing.assert_close(d[0, 0], _img([[1.5, 3, 5.5]])[0, 0])
    # A linear ramp is sampled exactly at the stride grid (r = 4: windows of 5 centred on 4i)
    ramp = torch.arange(1, 17, dtype=torch.float64).view(1, 1, 1, 16).expand(1, 1, 4, 16).contiguous()
    d, _ = downsample_depth(ramp, size=(1, 4), align="stride")
    torch.testing.assert_close(d[0, 0, 0, 1:], ramp[0, 0, 0, 4::4][:3])
    with pytest.raises(ValueError, match=r"downsample_depth: align='stride' needs size = ceil\(input / r\)"):
        downsample_depth(torch.ones(1, 1, 5, 7), size=(4, 3), align="stride")
    with pytest.raises(ValueError, match="downsample_depth: align must be 'area' or 'stride', got 'x'"):
        downsample_depth(gt, size=(1, 3), align="x")


def test_multiscale_is_the_weighted_sum_of_per_scale_losses():
    gt = torch.rand(2, 1, 16, 12, dtype=torch.float64) * 3 + 1
    gt[gt < 1.5] = 0
    preds = [torch.rand(2, 1, 16 // 2 ** s, 12 // 2 ** s, dtype=torch.float64) * 3 + 1 for s in range(3)]
    gammas = (1.0, 0.5, 0.25)
    expected = 0.0
    for p, gamma in zip(preds, gammas):
        gs, ms = downsample_depth(gt, size=p.shape[-2:])
        expected = expected + gamma * hu_loss(p, gs, ms, lam=2.0, mu=0.5)
    got = multiscale_loss(preds, gt, gammas=gammas, lam=2.0, mu=0.5)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)
    # Changing one weight moves the total by exactly that scale's loss.
    bumped = multiscale_loss(preds, gt, gammas=(1.0, 1.5, 0.25), lam=2.0, mu=0.5)
    gs, ms = downsample_depth(gt, size=preds[1].shape[-2:])
    torch.testing.assert_close(bumped - got, hu_loss(preds[1], gs, ms, lam=2.0, mu=0.5), rtol=1e-10, atol=1e-12)
    module = MultiScaleHuLoss(gammas, lam=2.0, mu=0.5)
    torch.testing.assert_close(module(preds, gt), got, rtol=0, atol=0)


def test_multiscale_default_gammas_five_scales():
    gt = torch.rand(1, 1, 32, 32) + 1
    preds = [torch.rand(1, 1, 32 >> s, 32 >> s) + 1 for s in range(5)]
    expected = sum(g * hu_loss(p, *downsample_depth(gt, size=p.shape[-2:]))
                   for p, g in zip(preds, (1.0, 0.75, 0.5, 0.25, 0.125)))
    torch.testing.assert_close(MultiScaleHuLoss()(preds, gt), expected)
    assert "gammas=(1.0, 0.75, 0.5, 0.25, 0.125)" in repr(MultiScaleHuLoss())


# ------------------------------------------------------------------------------------------------------------ errors

def test_errors():
    p = torch.rand(1, 1, 4, 4)
    with pytest.raises(ValueError, match=r"losses\.hu_loss: gt must have the shape of pred"):
        hu_loss(p, torch.rand(1, 1, 4, 5))
    with pytest.raises(ValueError, match=r"losses\.depth_loss: pred must be a \[B, 1, H, W\] tensor, got \[4, 4\]"):
        depth_loss(p[0, 0], p[0, 0])
    with pytest.raises(ValueError, match=r"losses\.normal_loss: mask must be a bool tensor"):
        normal_loss(p, p, torch.ones_like(p))
    with pytest.raises(ValueError, match=r"losses\.hu_loss: alpha must be > 0"):
        hu_loss(p, p, alpha=0.0)
    with pytest.raises(ValueError, match=r"multiscale_loss: gammas must have one weight per prediction"):
        multiscale_loss([p, p[..., ::2, ::2]], p)
    with pytest.raises(ValueError, match=r"multiscale_loss: preds\[0\] is 8 x 8, larger than gt"):
        multiscale_loss([torch.rand(1, 1, 8, 8)], p, gammas=(1.0,))
    with pytest.raises(ValueError, match=r"multiscale_loss: preds must be a non-empty list"):
        multiscale_loss(p, p)
    with pytest.raises(ValueError, match=r"downsample_depth: size must lie in \[1, 4\] x \[1, 4\]"):
        downsample_depth(p, size=(0, 2))


# ---- scaled L2 ------------------------------------------------------------------------------------------------------
def test_scaled_l2_loss_values_scale_invariance_and_mask():
    from pointfusion.losses import multiscale_loss, scaled_l2_loss

    g = torch.Generator().manual_seed(0)
    gt = 1 + 4 * torch.rand(2, 1, 6, 7, generator=g, dtype=torch.float64)
    gt[0, 0, 0, :3] = 0                                                   # holes do not count
    pred = gt * (1 + 0.2 * torch.randn(gt.shape, generator=g, dtype=torch.float64))
    want = []
    for b in range(2):
        m = gt[b] > 0
        want.append((((pred[b] - gt[b]) / gt[b][m].mean())[m] ** 2).mean())
    torch.testing.assert_close(scaled_l2_loss(pred, gt), torch.stack(want).mean())
    torch.testing.assert_close(scaled_l2_loss(7 * pred, 7 * gt), scaled_l2_loss(pred, gt))  # scale-free
    assert scaled_l2_loss(gt, gt) == 0 and scaled_l2_loss(pred, torch.zeros_like(gt)) == 0  # no valid pixel: 0
    one = multiscale_loss([pred], gt, gammas=(1.0,))
    torch.testing.assert_close(multiscale_loss([pred], gt, gammas=(1.0,), l2=2.0), one + 2 * scaled_l2_loss(pred, gt))
    torch.autograd.gradcheck(lambda p: scaled_l2_loss(p, gt), pred.clone().requires_grad_())
