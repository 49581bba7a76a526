// Backend-independent part of pointfusion::densify: the input checks and the argument preparation shared by the
// CPU and CUDA glue (densify_args.h). The fake kernel in pointfusion/ops/densify.py mirrors the checks message for
// message (the lengths value check runs in Python for CUDA tensors, when validation is on).
#include <ATen/ATen.h>

#include <cmath>

#include "pointfusion/checks.h"
#include "pointfusion/densify_args.h"
#include "pointfusion/ops.h"

namespace pointfusion {

void check_densify_inputs(const at::Tensor& uv, const at::Tensor& depth, const c10::optional<at::Tensor>& lengths,
                          int64_t height, int64_t width, int64_t sectors, double power) {
  constexpr const char* op = "densify";
  PF_CHECK(uv.dim() == 3 && uv.size(2) == 2, op, "uv must be [B, N, 2], got ", uv.sizes());
  PF_CHECK(at::isFloatingType(uv.scalar_type()), op, "uv must be float16, bfloat16, float32 or float64, got ",
           uv.scalar_type());
  PF_CHECK(depth.dim() == 2 && depth.size(0) == uv.size(0) && depth.size(1) == uv.size(1), op,
           "depth must be [B, N] = [", uv.size(0), ", ", uv.size(1), "] like uv, got ", depth.sizes());
  PF_CHECK(depth.scalar_type() == uv.scalar_type(), op, "uv and depth must have the same dtype, got ", uv.scalar_type(),
           " and ", depth.scalar_type());
  PF_CHECK(depth.device() == uv.device(), op, "uv and depth must be on the same device, got ", uv.device(), " and ",
           depth.device());
  check_lengths(lengths, op, "lengths", uv.size(0), uv.device());
  PF_CHECK_VALUE(height > 0 && width > 0, op, "image_size (H, W) must be positive, got (", height, ", ", width, ")");
  PF_CHECK_VALUE(sectors == 1 || sectors == 4 || sectors == 8, op, "sectors must be 1, 4 or 8, got ", sectors);
  PF_CHECK_VALUE(std::isfinite(power) && power >= 0.0, op, "power must be a finite number >= 0, got ", power);
}

DensifyArgs densify_args(const at::Tensor& uv, const at::Tensor& depth, const c10::optional<at::Tensor>& lengths,
                         int64_t height, int64_t width, int64_t sectors, double power, c10::DeviceType backend) {
  check_densify_inputs(uv, depth, lengths, height, width, sectors, power);
  TORCH_INTERNAL_ASSERT(uv.device().type() == backend);
  if (backend == c10::DeviceType::CPU) check_lengths_values_cpu(lengths, "densify", "lengths", uv.size(1), "N");
  const at::ScalarType in_type = uv.scalar_type();
  const at::ScalarType compute_type = in_type == at::kDouble ? at::kDouble : at::kFloat;
  const at::Tensor u = uv.to(compute_type).contiguous();
  const int64_t B = uv.size(0);
  return DensifyArgs{B,
                     uv.size(1),
                     height,
                     width,
                     in_type,
                     compute_type,
                     u,
                     depth.to(compute_type).contiguous(),
                     lengths.has_value() ? lengths->contiguous() : at::Tensor(),
                     at::empty({B, 1, height, width}, u.options()),
                     at::empty({B, 1, height, width}, u.options())};
}

const int64_t* DensifyArgs::lengths_ptr() const { return lengths.defined() ? lengths.data_ptr<int64_t>() : nullptr; }

std::tuple<at::Tensor, at::Tensor> DensifyArgs::result() const {
  if (in_type != compute_type) return {dense.to(in_type), distance.to(in_type)};
  return {dense, distance};
}

}  // namespace pointfusion
