// CUDA glue of pointfusion::project_points and pointfusion::sparse_depth: checks, device guard, stream,
// allocation, dtype dispatch; the kernels are in projection_kernel.cu (and, for the mean depth, the pixel
// segments of scatter_kernel.cu) and see no torch headers (house_style §4.1). The value checks that need a sync
// (intrinsics, lengths, pix ranges) run in Python when validation is on.
#include <ATen/ATen.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "pointfusion/checks.h"
#include "pointfusion/ops.h"
#include "pointfusion/projection_launch.h"
#include "pointfusion/scatter_launch.h"

namespace pointfusion {
namespace {

void check_launch(cudaError_t err, const char* op) {
  TORCH_CHECK(err == cudaSuccess, "pointfusion::", op, ": CUDA kernel launch failed: ", cudaGetErrorString(err));
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor> project_points_cuda(const at::Tensor& points,
                                                                   const at::Tensor& intrinsics,
                                                                   const c10::optional<at::Tensor>& extrinsics,
                                                                   const c10::optional<at::Tensor>& lengths,
                                                                   int64_t height, int64_t width) {
  check_project_points_inputs(points, intrinsics, extrinsics, lengths, height, width);
  TORCH_INTERNAL_ASSERT(points.device().is_cuda());
  const c10::cuda::OptionalCUDAGuard guard(points.device());
  const int64_t B = points.size(0), N = points.size(1);
  const at::Tensor p = points.contiguous();
  const at::Tensor K = intrinsics.contiguous();
  const at::Tensor E = extrinsics.has_value() ? extrinsics->contiguous() : at::Tensor();
  const at::Tensor L = lengths.has_value() ? lengths->contiguous() : at::Tensor();
  at::Tensor pix = at::empty({B, N}, p.options().dtype(at::kLong));
  at::Tensor uv = at::empty({B, N, 2}, p.options());
  at::Tensor depth = at::empty({B, N}, p.options());
  if (B * N == 0) return {uv, depth, pix};
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(p.scalar_type(), "pointfusion::project_points_cuda", [&] {
    check_launch(cuda::project_points_launch<scalar_t>(
                     p.data_ptr<scalar_t>(), K.data_ptr<scalar_t>(), K.dim() == 3 ? 9 : 0,
                     E.defined() ? E.data_ptr<scalar_t>() : nullptr, E.dim() == 3 ? 16 : 0,
                     L.defined() ? L.data_ptr<int64_t>() : nullptr, B, N, height, width, pix.data_ptr<int64_t>(),
                     uv.data_ptr<scalar_t>(), depth.data_ptr<scalar_t>(), stream),
                 "project_points");
  });
  return {uv, depth, pix};
}

std::tuple<at::Tensor, at::Tensor> sparse_depth_cuda(const at::Tensor& pix, const at::Tensor& depth,
                                                     int64_t height, int64_t width, c10::string_view reduce) {
  constexpr const char* op = "sparse_depth";
  check_sparse_depth_inputs(pix, depth, height, width, reduce);
  TORCH_INTERNAL_ASSERT(pix.device().is_cuda());
  const c10::cuda::OptionalCUDAGuard guard(pix.device());
  const int64_t B = pix.size(0), N = pix.size(1), P = height * width;
  const at::Tensor px = pix.contiguous();
  const at::Tensor d = depth.contiguous();
  at::Tensor depth_map = at::empty({B, 1, height, width}, d.options());
  at::Tensor mask = at::empty({B, 1, height, width}, d.options().dtype(at::kBool));
  if (B == 0) return {depth_map, mask};
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  if (reduce == "min") {
    AT_DISPATCH_FLOATING_TYPES(d.scalar_type(), "pointfusion::sparse_depth_cuda", [&] {
      check_launch(cuda::sparse_depth_min_launch<scalar_t>(px.data_ptr<int64_t>(), d.data_ptr<scalar_t>(), B, N, P,
                                                           depth_map.data_ptr<scalar_t>(), mask.data_ptr<bool>(),
                                                           stream),
                   op);
    });
    return {depth_map, mask};
  }
  // "mean": the one-channel mean scatter of the valid depths (deterministic, see scatter_kernel.cu).
  if (N == 0) return {depth_map.zero_(), mask.zero_()};
  const at::Tensor pix_valid = at::where(at::isfinite(d) & (d > 0), px, -1);
  at::Tensor counts = at::empty({B, P}, px.options().dtype(at::kInt));
  check_launch(cuda::pixel_counts_launch(pix_valid.data_ptr<int64_t>(), B, N, P, counts.data_ptr<int32_t>(), stream),
               op);
  mask.copy_(counts.gt(0).view({B, 1, height, width}));
  at::Tensor scratch;
  const cuda::PixelSegments seg = pixel_segments_cuda(pix_valid, P, scratch, op);
  AT_DISPATCH_FLOATING_TYPES(d.scalar_type(), "pointfusion::sparse_depth_cuda", [&] {
    check_launch(cuda::scatter_launch<scalar_t>(d.data_ptr<scalar_t>(), seg, B, 1, N, P, Reduce::Mean,
                                                depth_map.data_ptr<scalar_t>(), stream),
                 op);
  });
  return {depth_map, mask};
}

TORCH_LIBRARY_IMPL(pointfusion, CUDA, m) {
  m.impl("project_points", &project_points_cuda);
  m.impl("sparse_depth", &sparse_depth_cuda);
}

}  // namespace pointfusion
