// CUDA glue of pointfusion::project_points and pointfusion::sparse_depth: checks, device guard, stream,
// allocation, dtype dispatch; the kernels are in projection_kernel.cu (and, for the mean depth, the pixel
// segments of scatter_kernel.cu) and see no torch headers (docs/build.md, rule 1). The value checks that need a sync
// (intrinsics, lengths, pix ranges) run in Python when validation is on.
#include <ATen/ATen.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "pointfusion/checks.h"
#include "pointfusion/ops.h"
#include "pointfusion/projection_args.h"
#include "pointfusion/projection_launch.h"
#include "pointfusion/scatter_launch.h"

namespace pointfusion {

std::tuple<at::Tensor, at::Tensor, at::Tensor> project_points_cuda(const at::Tensor& points,
                                                                   const at::Tensor& intrinsics,
                                                                   const c10::optional<at::Tensor>& extrinsics,
                                                                   const c10::optional<at::Tensor>& lengths,
                                                                   int64_t height, int64_t width) {
  const ProjectPointsArgs a =
      project_points_args(points, intrinsics, extrinsics, lengths, height, width, c10::DeviceType::CUDA);
  const c10::cuda::OptionalCUDAGuard guard(points.device());
  if (a.B * a.N == 0) return {a.uv, a.depth, a.pix};
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(a.points.scalar_type(), "pointfusion::project_points_cuda", [&] {
    check_launch(cuda::project_points_launch<scalar_t>(a.points.data_ptr<scalar_t>(), a.K.data_ptr<scalar_t>(),
                                                       a.k_stride, a.E_ptr<scalar_t>(), a.e_stride, a.lengths_ptr(),
                                                       a.B, a.N, height, width, a.pix.data_ptr<int64_t>(),
                                                       a.uv.data_ptr<scalar_t>(), a.depth.data_ptr<scalar_t>(), stream),
                 "project_points");
  });
  return {a.uv, a.depth, a.pix};
}

std::tuple<at::Tensor, at::Tensor> sparse_depth_cuda(const at::Tensor& pix, const at::Tensor& depth, int64_t height,
                                                     int64_t width, c10::string_view reduce) {
  constexpr const char* op = "sparse_depth";
  const SparseDepthArgs a = sparse_depth_args(pix, depth, height, width, reduce, c10::DeviceType::CUDA);
  const c10::cuda::OptionalCUDAGuard guard(pix.device());
  const int64_t B = a.B, N = a.N, P = a.P;
  const at::Tensor &px = a.pix, &d = a.depth, &depth_map = a.depth_map, &mask = a.mask;
  if (B == 0) return {depth_map, mask};
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  if (!a.mean) {
    AT_DISPATCH_FLOATING_TYPES(d.scalar_type(), "pointfusion::sparse_depth_cuda", [&] {
      check_launch(
          cuda::sparse_depth_min_launch<scalar_t>(px.data_ptr<int64_t>(), d.data_ptr<scalar_t>(), B, N, P,
                                                  depth_map.data_ptr<scalar_t>(), mask.data_ptr<bool>(), stream),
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
