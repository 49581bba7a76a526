"""GPU diagnostics: the bf16 torch.compile failure's full traceback, and where an FKAConv call's time goes.

    python scripts/gpu_diag.py      (needs a CUDA device)
"""
import traceback

import torch
from torch.profiler import ProfilerActivity, profile

from pointfusion.models import PointFusion
from pointfusion.nn import FKAConv


def camera(H: int, W: int) -> torch.Tensor:
    """A pinhole K [1, 3, 3] for an H x W image (focal 0.8 W, principal point at the centre)."""
    f = 0.8 * W
    return torch.tensor([[[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]]])


def points_in_view(K: torch.Tensor, n: int, H: int, W: int) -> torch.Tensor:
    """[1, n, 3] camera-frame points that project inside the image, depths in [1, 5)."""
    u, v = torch.rand(1, n) * (W - 1), torch.rand(1, n) * (H - 1)
    z = 1.0 + 4.0 * torch.rand(1, n)
    return torch.stack([(u - K[:, 0, 2:3]) / K[:, 0, 0:1] * z, (v - K[:, 1, 2:3]) / K[:, 1, 1:2] * z, z], -1)


def compile_bf16() -> None:
    m = PointFusion().cuda().eval()
    K = camera(64, 96)
    rgb, pts = torch.rand(1, 3, 64, 96, device="cuda"), points_in_view(K, 100, 64, 96).cuda()
    c = torch.compile(m, fullgraph=True, backend="aot_eager")
    try:
        with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16):
            c(rgb, pts, K.cuda())
        print("bf16 compile (aot_eager): ok")
    except Exception:
        traceback.print_exc(limit=-25)


def profile_fkaconv() -> None:
    conv = FKAConv(64, 64).cuda().eval()
    x = torch.randn(8, 64, 500, device="cuda")
    pos = torch.rand(8, 3, 500, device="cuda")
    for _ in range(5):
        conv(x, pos)
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        for _ in range(10):
            conv(x, pos)
        torch.cuda.synchronize()
    print(prof.key_averages().table(sort_by="cpu_time_total", row_limit=30, max_name_column_width=50))
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25, max_name_column_width=50))


if __name__ == "__main__":
    compile_bf16()
    profile_fkaconv()
