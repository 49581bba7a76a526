// CUDA glue of pointfusion::densify: checks, device guard, stream, allocation, dtype dispatch, and the grid: the
// points sorted into their cells with ATen (a stable sort of the cell keys, so each cell keeps its points in index
// order as on the CPU and a band is summed in the same order; then the cells' starts by a binary search and the
// count table by two cumulative sums: no host sync, so the op can be captured in a CUDA graph).
// The kernels are in densify_kernel.cu and see no torch headers (docs/build.md, rule 1). The lengths value check that
// needs a sync runs in Python when validation is on.
#include <ATen/ATen.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include <limits>

#include "pointfusion/checks.h"
#include "pointfusion/densify_args.h"
#include "pointfusion/densify_common.h"
#include "pointfusion/densify_launch.h"
#include "pointfusion/ops.h"

namespace pointfusion {

std::tuple<at::Tensor, at::Tensor> densify_cuda(const at::Tensor& uv, const at::Tensor& depth,
                                                const c10::optional<at::Tensor>& lengths, int64_t height, int64_t width,
                                                int64_t sectors, double power) {
  constexpr const char* op = "densify";
  const DensifyArgs a = densify_args(uv, depth, lengths, height, width, sectors, power, c10::DeviceType::CUDA);
  const c10::cuda::OptionalCUDAGuard guard(uv.device());
  const int64_t B = a.B, N = a.N;
  const at::Tensor& u = a.uv;
  if (B > 0 && N == 0) {
    a.dense.zero_();
    a.distance.fill_(std::numeric_limits<double>::infinity());
  } else if (B > 0) {
    const int64_t cs = densify_cell_size(height, width, N);
    const int64_t GW = (width + cs - 1) / cs, GH = (height + cs - 1) / cs, cells = GW * GH;
    const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
    const at::TensorOptions long_opts = u.options().dtype(at::kLong);
    at::Tensor keys = at::empty({B * N}, long_opts);
    AT_DISPATCH_FLOATING_TYPES(a.compute_type, "pointfusion::densify_cuda_keys", [&] {
      check_launch(
          cuda::densify_keys_launch<scalar_t>(u.data_ptr<scalar_t>(), a.depth.data_ptr<scalar_t>(), a.lengths_ptr(), B,
                                              N, height, width, cs, GW, GH, keys.data_ptr<int64_t>(), stream),
          op);
    });
    // the points in cell order (stable: within a cell in index order; invalid points last)
    const auto sorted = at::sort(keys, /*stable=*/true, /*dim=*/0, /*descending=*/false);
    const at::Tensor& sorted_keys = std::get<0>(sorted);
    const at::Tensor& order = std::get<1>(sorted);
    const at::Tensor flat = u.view({B * N, 2});
    const at::Tensor su = flat.select(1, 0).index_select(0, order).contiguous();
    const at::Tensor sv = flat.select(1, 1).index_select(0, order).contiguous();
    const at::Tensor sz = a.depth.view({B * N}).index_select(0, order).contiguous();
    // cell c's points start at the first key >= c (c = B * cells: the end of the valid points)
    const at::Tensor cell_start =
        at::searchsorted(sorted_keys, at::arange(B * cells + 1, long_opts), /*out_int32=*/false, /*right=*/false)
            .contiguous();
    const at::Tensor per_cell =
        (cell_start.narrow(0, 1, B * cells) - cell_start.narrow(0, 0, B * cells)).view({B, GH, GW});
    const at::Tensor counts = at::constant_pad_nd(per_cell.cumsum(1).cumsum(2), {1, 0, 1, 0}, 0).contiguous();
    AT_DISPATCH_FLOATING_TYPES(a.compute_type, "pointfusion::densify_cuda", [&] {
      check_launch(cuda::densify_pixels_launch<scalar_t>(su.data_ptr<scalar_t>(), sv.data_ptr<scalar_t>(),
                                                         sz.data_ptr<scalar_t>(), cell_start.data_ptr<int64_t>(),
                                                         counts.data_ptr<int64_t>(), B, height, width, cs, GW, GH,
                                                         int(sectors), scalar_t(power), a.dense.data_ptr<scalar_t>(),
                                                         a.distance.data_ptr<scalar_t>(), stream),
                   op);
    });
  }
  return a.result();
}

TORCH_LIBRARY_IMPL(pointfusion, CUDA, m) { m.impl("densify", &densify_cuda); }

}  // namespace pointfusion
