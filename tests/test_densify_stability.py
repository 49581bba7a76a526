"""pointfusion.ops.densify is continuous in the point positions (issue 12): moves of 1e-6 of a point's depth or
1e-4 px change no pixel of the fill by more than 1e-3, on grid-sampled clouds (where the sector-nearest rule alone
is discontinuous) and on the bundled real frame. The rules: docs/ops_densify.md."""
from __future__ import annotations

import torch

from pointfusion.data import RGBDFolder, uniform_points
from pointfusion.ops import densify, densify_uv, project_points


def _edge_depth_map(H, W, g):
    """A depth map (metres) with depth edges: a slanted plane and six rectangles at other depths (1 to 5 m)."""
    yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    d = 2.0 + 0.01 * xx + 0.005 * yy
    for _ in range(6):
        y0, x0 = int(torch.randint(0, H - 5, (1,), generator=g)), int(torch.randint(0, W - 5, (1,), generator=g))
        h, w = int(torch.randint(5, H // 2, (1,), generator=g)), int(torch.randint(5, W // 2, (1,), generator=g))
        d[y0:y0 + h, x0:x0 + w] = float(torch.rand(1, generator=g, dtype=torch.float64)) * 4 + 1
    return d.float()


def _max_change(fill, pts, K, size, sectors, moves):
    """The largest relative change of the fill of ``pts`` over the point moves (functions of the points)."""
    a = fill(pts, K, size, sectors)
    worst = 0.0
    for move in moves:
        b = fill(move(pts), K, size, sectors)
        worst = max(worst, float(((b - a).abs() / a).max()))
    return worst


def _fill3d(pts, K, size, sectors):
    return densify(pts[None], K, size, sectors=sectors).depth


def _moves_3d(step):
    """Every point moved by ``step`` times its depth along +-x, +-y, +-z."""
    def move(axis, sign):
        def f(p):
            q = p.clone()
            q[:, axis] += sign * step * p[:, 2]
            return q
        return f
    return [move(a, s) for a in range(3) for s in (1.0, -1.0)]


def test_fill_is_stable_on_grid_sampled_clouds():
    # Issue 12: points sampled from depth maps sit on pixel centres up to float noise, where the old rules were
    # discontinuous (equidistant points, points on a sector boundary: 17-93% jumps for 1 um moves on TUM frames).
    # Now moving every point by 1e-6 of its depth (f = 100 px: ~1e-4 px in the image) or by 1e-4 px in uv changes
    # no pixel by more than 1e-3 (measured: 6e-4 with 4 sectors, 2e-4 with 8). With one sector the pixel is that
    # sector's band blend alone, whose slope is not diluted by other sectors: <= 1e-2 (measured 2.5e-3).
    g = torch.Generator().manual_seed(5)
    worst = {1: 0.0, 4: 0.0, 8: 0.0}
    for H, W in ((48, 64), (96, 128)):
        for frac in (0.005, 0.05, 0.5):
            d = _edge_depth_map(H, W, g)
            K = torch.tensor([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])
            pts = uniform_points(d, K, max(3, int(frac * H * W)), generator=g)
            proj = project_points(pts[None], K, (H, W))
            uv, z = proj.uv[0], proj.depth[0]

            def fill_uv(p, K, size, sectors, z=z):
                return densify_uv(p[None], z[None], size, sectors=sectors).depth

            uv_moves = [lambda p, d=d_: p + torch.tensor(d) for d_ in [(1e-4, 0.0), (-1e-4, 0.0), (0.0, 1e-4),
                                                                        (0.0, -1e-4), (1e-4, -1e-4)]]
            for sectors in (1, 4, 8):
                m3 = _max_change(_fill3d, pts, K, (H, W), sectors, _moves_3d(1e-6))
                m2 = _max_change(fill_uv, uv, None, (H, W), sectors, uv_moves)
                # the depths moved by 1e-6 relative: the fill is linear in them
                mz = float(((densify_uv(uv[None], z[None] * (1 + 1e-6), (H, W), sectors=sectors).depth
                             - fill_uv(uv, None, (H, W), sectors)).abs() / fill_uv(uv, None, (H, W), sectors)).max())
                worst[sectors] = max(worst[sectors], m3, m2, mz)
    print("max relative change per sectors:", {s: f"{w:.1e}" for s, w in worst.items()})
    assert worst[4] <= 1e-3 and worst[8] <= 1e-3, worst
    assert worst[1] <= 1e-2, worst


def test_fill_is_stable_on_the_real_frame():
    # the bundled TUM RGB-D frame (depth 1.5-9.3 m), points drawn as pointfusion eval draws them (uniform, at pixel
    # centres), every point moved by 1 um along +-x, +-y, +-z (up to ~4e-4 px at f = 525): measured 4.5e-4; the old
    # rules changed pixels by 17-93% on the TUM fr1/rpy frames
    from tiny_model import TUM

    frame = RGBDFolder(TUM)[0]
    d, K = frame["depth"][0], frame["intrinsics"].float()
    H, W = d.shape
    worst = 0.0
    for n in (200, 2000):
        pts = uniform_points(d, K, n, generator=torch.Generator().manual_seed(n))
        for sectors in (4, 8):
            um = [lambda p, a=a, s=s: p + s * 1e-6 * torch.eye(3)[a] for a in range(3) for s in (1.0, -1.0)]
            worst = max(worst, _max_change(_fill3d, pts, K, (H, W), sectors, um))
    print(f"max relative change, 1 um: {worst:.1e}")
    assert worst <= 1e-3
