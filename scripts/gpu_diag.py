"""GPU diagnostics: the bf16 torch.compile failure's full traceback, and where an FKAConv call's time goes."""
import sys, traceback, time
import torch
sys.path.insert(0, "tests")
from test_model import camera, points_in_view
from pointfusion.models import PointFusion

m = PointFusion().cuda().eval()
K = camera(1, 64, 96).cuda()
rgb, pts = torch.rand(1, 3, 64, 96, device="cuda"), points_in_view(1, 100, K.cpu(), 64, 96).cuda()
c = torch.compile(m, fullgraph=True, backend="aot_eager")
try:
    with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16):
        c(rgb, pts, K)
    print("bf16 compile (aot_eager): ok")
except Exception:
    traceback.print_exc(limit=-25)

from torch.profiler import ProfilerActivity, profile
from pointfusion.nn import FKAConv
conv = FKAConv(64, 64).cuda().eval()
x = torch.randn(8, 64, 500, device="cuda"); pos = torch.rand(8, 3, 500, device="cuda")
for _ in range(5):
    conv(x, pos)
torch.cuda.synchronize()
with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
    for _ in range(10):
        conv(x, pos)
    torch.cuda.synchronize()
print(prof.key_averages().table(sort_by="cpu_time_total", row_limit=30, max_name_column_width=50))
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25, max_name_column_width=50))
