// CUDA glue of pointfusion::densify: checks, device guard, stream, allocation, dtype dispatch, and the grid: the
// points sorted into their cells with ATen (a stable sort of the cell keys, then the cells' starts by a binary
// search and the count table by two cumulative sums: no host sync, so the op can be captured in a CUDA graph).
// The kernels are in densify_kernel.cu and see no torch headers (house_style §4.1). The lengths value check that
// needs a sync runs in Python when validation is on.
#include <ATen/ATen.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include <limits>

#include "pointfusion/checks.h"
#include "pointfusion/densify_common.h"
#include "pointfusion/densify_launch.h"
#include "pointfusion/ops.h"

namespace pointfusion {
namespace {

void check_launch(cudaError_t err, const char* op) {
  TORCH_CHECK(err == cudaSuccess, "pointfusion::", op, ": CUDA kernel launch failed: ", cudaGetErrorString(err));
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> densify_cuda(const at::Tensor& uv, const at::Tensor& depth,
                                                const c10::optional<at::Tensor>& lengths, int64_t height,
                                                int64_t width, int64_t sectors, double power) {
  constexpr const char* op = "densify";
  check_densify_inputs(uv, depth, lengths, height, width, sectors, power);
  TORCH_INTERNAL_ASSERT(uv.device().is_cuda());
  const c10::cuda::OptionalCUDAGuard guard(uv.device());
  const int64_t B = uv.size(0), N = uv.size(1);
  const at::ScalarType in_type = uv.scalar_type();
  const at::ScalarType compute_type = in_type == at::kDouble ? at::kDouble : at::kFloat;
  const at::Tensor u = uv.to(compute_type).contiguous();
  const at::Tensor d = depth.to(compute_type).contiguous();
  const at::Tensor L = lengths.has_value() ? lengths->contiguous() : at::Tensor();
  at::Tensor dense = at::empty({B, 1, height, width}, u.options());
  at::Tensor distance = at::empty({B, 1, height, width}, u.options());
  if (B > 0 && N == 0) {
    dense.zero_();
    distance.fill_(std::numeric_limits<double>::infinity());
  } else if (B > 0) {
    const int64_t cs = densify_cell_size(height, width, N);
    const int64_t GW = (width + cs - 1) / cs, GH = (height + cs - 1) / cs, cells = GW * GH;
    const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
    const at::TensorOptions long_opts = u.options().dtype(at::kLong);
    at::Tensor keys = at::empty({B * N}, long_opts);
    AT_DISPATCH_FLOATING_TYPES(compute_type, "pointfusion::densify_cuda_keys", [&] {
      check_launch(cuda::densify_keys_launch<scalar_t>(u.data_ptr<scalar_t>(), d.data_ptr<scalar_t>(),
                                                       L.defined() ? L.data_ptr<int64_t>() : nullptr, B, N, height,
                                                       width, cs, GW, GH, keys.data_ptr<int64_t>(), stream),
                   op);
    });
    // the points in cell order (stable: within a cell in index order; invalid points last)
    const auto sorted = at::sort(keys, /*stable=*/true, /*dim=*/0, /*descending=*/false);
    const at::Tensor& sorted_keys = std::get<0>(sorted);
    const at::Tensor& order = std::get<1>(sorted);
    const at::Tensor flat = u.view({B * N, 2});
    const at::Tensor su = flat.select(1, 0).index_select(0, order).contiguous();
    const at::Tensor sv = flat.select(1, 1).index_select(0, order).contiguous();
    const at::Tensor sz = d.view({B * N}).index_select(0, order).contiguous();
    const at::Tensor sidx = order.remainder(N).contiguous();
    // cell c's points start at the first key >= c (c = B * cells: the end of the valid points)
    const at::Tensor cell_start =
        at::searchsorted(sorted_keys, at::arange(B * cells + 1, long_opts), /*out_int32=*/false, /*right=*/false)
            .contiguous();
    const at::Tensor per_cell = (cell_start.narrow(0, 1, B * cells) - cell_start.narrow(0, 0, B * cells))
                                    .view({B, GH, GW});
    const at::Tensor counts = at::constant_pad_nd(per_cell.cumsum(1).cumsum(2), {1, 0, 1, 0}, 0).contiguous();
    AT_DISPATCH_FLOATING_TYPES(compute_type, "pointfusion::densify_cuda", [&] {
      check_launch(cuda::densify_pixels_launch<scalar_t>(
                       su.data_ptr<scalar_t>(), sv.data_ptr<scalar_t>(), sz.data_ptr<scalar_t>(),
                       sidx.data_ptr<int64_t>(), cell_start.data_ptr<int64_t>(), counts.data_ptr<int64_t>(), B,
                       height, width, cs, GW, GH, int(sectors), scalar_t(power), dense.data_ptr<scalar_t>(),
                       distance.data_ptr<scalar_t>(), stream),
                   op);
    });
  }
  if (in_type != compute_type) return {dense.to(in_type), distance.to(in_type)};
  return {dense, distance};
}

TORCH_LIBRARY_IMPL(pointfusion, CUDA, m) { m.impl("densify", &densify_cuda); }

}  // namespace pointfusion
