// CUDA glue of pointfusion::scatter_to_image and pointfusion::gather_from_image (and their backward ops):
// checks, device guard, stream, allocation, dtype dispatch; the kernels are in scatter_kernel.cu and see no torch
// headers (docs/build.md, rule 1). pix value checks (a sync) run in Python when validation is on; the kernels treat
// out-of-range values as -1.
#include <ATen/ATen.h>
#include <ATen/Context.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include <cstdint>
#include <limits>
#include <type_traits>

#include "pointfusion/checks.h"
#include "pointfusion/image_view.h"
#include "pointfusion/ops.h"
#include "pointfusion/scatter_args.h"
#include "pointfusion/scatter_launch.h"

namespace pointfusion {
namespace {

// The CUDA type behind each torch dtype (same layout, so data pointers are reinterpreted).
template <typename T> struct CudaType { using type = T; };
template <> struct CudaType<at::Half> { using type = __half; };
template <> struct CudaType<at::BFloat16> { using type = __nv_bfloat16; };

template <typename scalar_t> auto cuda_ptr(const at::Tensor& t) {
  return reinterpret_cast<typename CudaType<scalar_t>::type*>(t.data_ptr<scalar_t>());
}

// reduce-scatter of values [B, C, N] into [B, C, H, W] over the sorted segments: deterministic.
at::Tensor scatter_sorted(const at::Tensor& values, const at::Tensor& pix, int64_t height, int64_t width, Reduce reduce,
                          const char* op) {
  const ScatterArgs a = scatter_args(values, pix, height, width);
  if (a.out.numel() == 0) return a.out;
  if (a.N == 0) return a.out.zero_();
  at::Tensor scratch;
  const cuda::PixelSegments seg = pixel_segments_cuda(a.pix, a.P, scratch, op);
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, a.values.scalar_type(), "pointfusion::scatter_cuda", [&] {
    check_launch(cuda::scatter_launch(cuda_ptr<scalar_t>(a.values), seg, a.B, a.C, a.N, a.P, reduce,
                                      cuda_ptr<scalar_t>(a.out), stream),
                 op);
  });
  return a.out;
}

// out [B, C, N] = image at the points' pixels (divided by the pixel's point count when divide_by_count).
at::Tensor gather_cuda(const at::Tensor& image, const at::Tensor& pix, bool divide_by_count, const char* op) {
  const GatherArgs a = gather_args(image, pix);
  if (a.out.numel() == 0) return a.out;
  const int64_t* px = a.pix.data_ptr<int64_t>();
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  at::Tensor counts;
  if (divide_by_count) {
    counts = at::empty({a.B, a.P}, a.pix.options().dtype(at::kInt));
    check_launch(cuda::pixel_counts_launch(px, a.B, a.N, a.P, counts.data_ptr<int32_t>(), stream), op);
  }
  const ImageView& img = a.image;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, image.scalar_type(), "pointfusion::gather_cuda", [&] {
    check_launch(cuda::gather_launch(cuda_ptr<scalar_t>(img.tensor), img.sB, img.sC, img.sP, img.channels_last(), px,
                                     divide_by_count ? counts.data_ptr<int32_t>() : nullptr, a.B, a.C, a.N, a.P,
                                     cuda_ptr<scalar_t>(a.out), stream),
                 op);
  });
  return a.out;
}

}  // namespace

cuda::PixelSegments pixel_segments_cuda(const at::Tensor& pix, int64_t P, at::Tensor& scratch, const char* op) {
  const int64_t B = pix.size(0), N = pix.size(1);
  TORCH_CHECK(
      B * N > 0 && B * N < std::numeric_limits<int32_t>::max() && B * P < int64_t(std::numeric_limits<uint32_t>::max()),
      "pointfusion::", op, ": the CUDA kernels need B * N < 2^31 points and B * H * W < 2^32 - 1 pixels, ",
      "got B = ", B, ", N = ", N, ", H * W = ", P);
  const size_t bytes = cuda::pixel_segments_scratch_bytes(B, N, P);
  TORCH_CHECK(bytes > 0, "pointfusion::", op, ": cub cannot size the sort by pixel");
  scratch = at::empty({int64_t(bytes)}, pix.options().dtype(at::kByte));
  cuda::PixelSegments seg;
  check_launch(cuda::pixel_segments_build(pix.data_ptr<int64_t>(), B, N, P, scratch.data_ptr(), bytes, &seg,
                                          at::cuda::getCurrentCUDAStream()),
               op);
  return seg;
}

at::Tensor scatter_to_image_cuda(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                                 c10::string_view reduce) {
  const Reduce r = scatter_to_image_entry(features, pix, height, width, reduce, c10::DeviceType::CUDA);
  const c10::cuda::OptionalCUDAGuard guard(features.device());
  return scatter_sorted(features, pix, height, width, r, "scatter_to_image");
}

at::Tensor scatter_to_image_backward_cuda(const at::Tensor& grad_out, const at::Tensor& pix,
                                          const c10::optional<at::Tensor>& features,
                                          const c10::optional<at::Tensor>& out, c10::string_view reduce) {
  constexpr const char* op = "_scatter_to_image_backward";
  const Reduce r = scatter_to_image_backward_entry(grad_out, pix, features, out, reduce, c10::DeviceType::CUDA);
  const c10::cuda::OptionalCUDAGuard guard(grad_out.device());
  if (r != Reduce::Max) return gather_cuda(grad_out, pix, r == Reduce::Mean, op);
  const ScatterMaxBackwardArgs a = scatter_max_backward_args(grad_out, pix, *features, *out);
  if (a.grad_features.numel() == 0) return a.grad_features;
  at::Tensor scratch;
  const cuda::PixelSegments seg = pixel_segments_cuda(a.pix, a.P, scratch, op);
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  const ImageView& g = a.grad;
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, a.features.scalar_type(), "pointfusion::scatter_max_bwd_cuda", [&] {
        check_launch(cuda::scatter_max_backward_launch(cuda_ptr<scalar_t>(g.tensor), g.sB, g.sC, g.sP,
                                                       cuda_ptr<scalar_t>(a.features), cuda_ptr<scalar_t>(a.out), seg,
                                                       a.B, a.C, a.N, a.P, cuda_ptr<scalar_t>(a.grad_features), stream),
                     op);
      });
  return a.grad_features;
}

at::Tensor gather_from_image_cuda(const at::Tensor& image, const at::Tensor& pix) {
  gather_from_image_entry(image, pix, c10::DeviceType::CUDA);
  const c10::cuda::OptionalCUDAGuard guard(image.device());
  return gather_cuda(image, pix, false, "gather_from_image");
}

at::Tensor gather_from_image_backward_cuda(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height,
                                           int64_t width) {
  constexpr const char* op = "_gather_from_image_backward";
  gather_from_image_backward_entry(grad_out, pix, height, width, c10::DeviceType::CUDA);
  const c10::cuda::OptionalCUDAGuard guard(grad_out.device());
  // Deterministic algorithms requested: the sorted sum-scatter instead of float atomics.
  if (at::globalContext().deterministicAlgorithms()) {
    return scatter_sorted(grad_out, pix, height, width, Reduce::Sum, op);
  }

  const int64_t B = grad_out.size(0), C = grad_out.size(1), N = grad_out.size(2), P = height * width;
  const at::Tensor g = grad_out.contiguous();
  const at::Tensor px = pix.contiguous();
  const at::ScalarType acc_type = g.scalar_type() == at::kDouble ? at::kDouble : at::kFloat;
  at::Tensor acc = at::empty({B, C, height, width}, g.options().dtype(acc_type));
  if (acc.numel() == 0) return acc.to(g.scalar_type());
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, g.scalar_type(), "pointfusion::gather_bwd_cuda", [&] {
    using acc_t = typename std::conditional<std::is_same<scalar_t, double>::value, double, float>::type;
    check_launch(cuda::gather_backward_atomic_launch(cuda_ptr<scalar_t>(g), px.data_ptr<int64_t>(), B, C, N, P,
                                                     acc.data_ptr<acc_t>(), stream),
                 op);
  });
  return acc.to(g.scalar_type());
}

TORCH_LIBRARY_IMPL(pointfusion, CUDA, m) {
  m.impl("scatter_to_image", &scatter_to_image_cuda);
  m.impl("_scatter_to_image_backward", &scatter_to_image_backward_cuda);
  m.impl("gather_from_image", &gather_from_image_cuda);
  m.impl("_gather_from_image_backward", &gather_from_image_backward_cuda);
}

}  // namespace pointfusion
