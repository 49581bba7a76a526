// Backend-independent part of pointfusion::scatter_to_image and pointfusion::gather_from_image (and their
// backward ops): the input checks and the argument preparation shared by the CPU and CUDA glue (scatter_args.h).
// The fake kernels in pointfusion/ops/scatter.py mirror the checks message for message.
#include <ATen/ATen.h>

#include "pointfusion/checks.h"
#include "pointfusion/ops.h"
#include "pointfusion/scatter_args.h"

namespace pointfusion {

void check_pix(const at::Tensor& pix, const char* op, int64_t B, int64_t N, const at::Device& device) {
  if (N < 0) {  // any number of points
    PF_CHECK(pix.dim() == 2 && pix.size(0) == B, op, "pix must be [B, N] with B = ", B, ", got ", pix.sizes());
  } else {
    PF_CHECK(pix.dim() == 2 && pix.size(0) == B && pix.size(1) == N, op, "pix must be [B, N] = [", B, ", ", N,
             "], got ", pix.sizes());
  }
  PF_CHECK(pix.scalar_type() == at::kLong, op, "pix must be int64, got ", pix.scalar_type());
  PF_CHECK(pix.device() == device, op, "pix must be on ", device, " like the other inputs, got ", pix.device());
}

void check_pix_values_cpu(const at::Tensor& pix, const char* op, int64_t P) {
  if (!pix.device().is_cpu() || pix.numel() == 0) return;
  const int64_t lo = pix.min().item<int64_t>();
  const int64_t hi = pix.max().item<int64_t>();
  PF_CHECK_VALUE(lo >= -1 && hi < P, op, "pix must lie in [-1, H*W) = [-1, ", P, "), got values in [", lo, ", ", hi,
                 "]");
}

Reduce parse_scatter_reduce(c10::string_view reduce, const char* op) {
  if (reduce == "sum") return Reduce::Sum;
  if (reduce == "mean") return Reduce::Mean;
  PF_CHECK_VALUE(reduce == "max", op, "reduce must be 'sum', 'mean' or 'max', got '", reduce, "'");
  return Reduce::Max;
}

void check_scatter_to_image_inputs(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                                   c10::string_view reduce) {
  constexpr const char* op = "scatter_to_image";
  PF_CHECK(features.dim() == 3, op, "features must be [B, C, N], got ", features.sizes());
  PF_CHECK(at::isFloatingType(features.scalar_type()), op, "features must be a floating-point tensor, got ",
           features.scalar_type());
  check_pix(pix, op, features.size(0), features.size(2), features.device());
  PF_CHECK_VALUE(height > 0 && width > 0, op, "image_size (H, W) must be positive, got (", height, ", ", width, ")");
  parse_scatter_reduce(reduce, op);
}

void check_scatter_to_image_backward_inputs(const at::Tensor& grad_out, const at::Tensor& pix,
                                            const c10::optional<at::Tensor>& features,
                                            const c10::optional<at::Tensor>& out, c10::string_view reduce) {
  constexpr const char* op = "_scatter_to_image_backward";
  PF_CHECK(grad_out.dim() == 4 && at::isFloatingType(grad_out.scalar_type()), op,
           "grad_out must be a floating-point [B, C, H, W], got ", grad_out.scalar_type(), " ", grad_out.sizes());
  check_pix(pix, op, grad_out.size(0), -1, grad_out.device());
  if (parse_scatter_reduce(reduce, op) != Reduce::Max) return;
  PF_CHECK(features.has_value() && out.has_value(), op, "reduce='max' needs features and out");
  const int64_t B = grad_out.size(0), C = grad_out.size(1), N = pix.size(1);
  PF_CHECK(features->sizes() == at::IntArrayRef({B, C, N}), op, "features must be [B, C, N] = [", B, ", ", C, ", ", N,
           "], got ", features->sizes());
  PF_CHECK(out->sizes() == grad_out.sizes(), op, "out must be ", grad_out.sizes(), " like grad_out, got ",
           out->sizes());
  PF_CHECK(features->scalar_type() == grad_out.scalar_type() && out->scalar_type() == grad_out.scalar_type(), op,
           "features, out and grad_out must have the same dtype, got ", features->scalar_type(), ", ",
           out->scalar_type(), " and ", grad_out.scalar_type());
  PF_CHECK(features->device() == grad_out.device() && out->device() == grad_out.device(), op,
           "features, out and grad_out must be on the same device");
}

void check_gather_from_image_inputs(const at::Tensor& image, const at::Tensor& pix) {
  constexpr const char* op = "gather_from_image";
  PF_CHECK(image.dim() == 4, op, "image must be [B, C, H, W], got ", image.sizes());
  PF_CHECK(at::isFloatingType(image.scalar_type()), op, "image must be a floating-point tensor, got ",
           image.scalar_type());
  PF_CHECK(image.size(2) > 0 && image.size(3) > 0, op, "image must have H, W > 0, got ", image.sizes());
  check_pix(pix, op, image.size(0), -1, image.device());
}

void check_gather_from_image_backward_inputs(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height,
                                             int64_t width) {
  constexpr const char* op = "_gather_from_image_backward";
  PF_CHECK(grad_out.dim() == 3 && at::isFloatingType(grad_out.scalar_type()), op,
           "grad_out must be a floating-point [B, C, N], got ", grad_out.scalar_type(), " ", grad_out.sizes());
  check_pix(pix, op, grad_out.size(0), grad_out.size(2), grad_out.device());
  PF_CHECK_VALUE(height > 0 && width > 0, op, "image_size (H, W) must be positive, got (", height, ", ", width, ")");
}

// ---- entries and kernel arguments (scatter_args.h) -------------------------------------------------------------
Reduce scatter_to_image_entry(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                              c10::string_view reduce, c10::DeviceType backend) {
  constexpr const char* op = "scatter_to_image";
  check_scatter_to_image_inputs(features, pix, height, width, reduce);
  TORCH_INTERNAL_ASSERT(features.device().type() == backend);
  if (backend == c10::DeviceType::CPU) check_pix_values_cpu(pix, op, height * width);
  return parse_scatter_reduce(reduce, op);
}

Reduce scatter_to_image_backward_entry(const at::Tensor& grad_out, const at::Tensor& pix,
                                       const c10::optional<at::Tensor>& features, const c10::optional<at::Tensor>& out,
                                       c10::string_view reduce, c10::DeviceType backend) {
  constexpr const char* op = "_scatter_to_image_backward";
  check_scatter_to_image_backward_inputs(grad_out, pix, features, out, reduce);
  TORCH_INTERNAL_ASSERT(grad_out.device().type() == backend);
  if (backend == c10::DeviceType::CPU) check_pix_values_cpu(pix, op, grad_out.size(2) * grad_out.size(3));
  return parse_scatter_reduce(reduce, op);
}

void gather_from_image_entry(const at::Tensor& image, const at::Tensor& pix, c10::DeviceType backend) {
  check_gather_from_image_inputs(image, pix);
  TORCH_INTERNAL_ASSERT(image.device().type() == backend);
  if (backend == c10::DeviceType::CPU) check_pix_values_cpu(pix, "gather_from_image", image.size(2) * image.size(3));
}

void gather_from_image_backward_entry(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height, int64_t width,
                                      c10::DeviceType backend) {
  check_gather_from_image_backward_inputs(grad_out, pix, height, width);
  TORCH_INTERNAL_ASSERT(grad_out.device().type() == backend);
  if (backend == c10::DeviceType::CPU) check_pix_values_cpu(pix, "_gather_from_image_backward", height * width);
}

ScatterArgs scatter_args(const at::Tensor& values, const at::Tensor& pix, int64_t height, int64_t width) {
  const at::Tensor v = values.contiguous();
  return ScatterArgs{v.size(0),
                     v.size(1),
                     v.size(2),
                     height * width,
                     v,
                     pix.contiguous(),
                     at::empty({v.size(0), v.size(1), height, width}, v.options())};
}

GatherArgs gather_args(const at::Tensor& image, const at::Tensor& pix) {
  const int64_t B = image.size(0), C = image.size(1), N = pix.size(1);
  return GatherArgs{image_view(image),
                    B,
                    C,
                    N,
                    image.size(2) * image.size(3),
                    pix.contiguous(),
                    at::empty({B, C, N}, image.options().memory_format(at::MemoryFormat::Contiguous))};
}

ScatterMaxBackwardArgs scatter_max_backward_args(const at::Tensor& grad_out, const at::Tensor& pix,
                                                 const at::Tensor& features, const at::Tensor& out) {
  const at::Tensor f = features.contiguous();
  return ScatterMaxBackwardArgs{image_view(grad_out),
                                grad_out.size(0),
                                grad_out.size(1),
                                pix.size(1),
                                grad_out.size(2) * grad_out.size(3),
                                f,
                                out.contiguous(),
                                pix.contiguous(),
                                at::empty({grad_out.size(0), grad_out.size(1), pix.size(1)}, f.options())};
}

}  // namespace pointfusion
