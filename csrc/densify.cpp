// Backend-independent part of pointfusion::densify: the input checks shared by the CPU and CUDA kernels. The fake
// kernel in pointfusion/ops/densify.py mirrors them message for message (the lengths value check runs in Python
// for CUDA tensors, when validation is on).
#include <ATen/ATen.h>

#include <cmath>

#include "pointfusion/checks.h"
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
  PF_CHECK(depth.scalar_type() == uv.scalar_type(), op, "uv and depth must have the same dtype, got ",
           uv.scalar_type(), " and ", depth.scalar_type());
  PF_CHECK(depth.device() == uv.device(), op, "uv and depth must be on the same device, got ", uv.device(), " and ",
           depth.device());
  check_lengths(lengths, op, "lengths", uv.size(0), uv.device());
  PF_CHECK_VALUE(height > 0 && width > 0, op, "image_size (H, W) must be positive, got (", height, ", ", width,
                 ")");
  PF_CHECK_VALUE(sectors == 1 || sectors == 4 || sectors == 8, op, "sectors must be 1, 4 or 8, got ", sectors);
  PF_CHECK_VALUE(std::isfinite(power) && power >= 0.0, op, "power must be a finite number >= 0, got ", power);
}

}  // namespace pointfusion
