// Backend-independent part of pointfusion::project_points and pointfusion::sparse_depth: the input checks and the
// argument preparation shared by the CPU and CUDA glue (projection_args.h). The fake kernels in
// pointfusion/ops/projection.py mirror the checks message for message (the value checks run in Python for CUDA
// tensors, when validation is on).
#include <ATen/ATen.h>

#include <cmath>

#include "pointfusion/checks.h"
#include "pointfusion/ops.h"
#include "pointfusion/projection_args.h"

namespace pointfusion {
namespace {

// A [3, 3] / [B, 3, 3] (or [4, 4] / [B, 4, 4]) camera matrix: shape, dtype and device of points.
void check_camera_matrix(const at::Tensor& m, const at::Tensor& points, const char* name, int64_t size) {
  constexpr const char* op = "project_points";
  const int64_t B = points.size(0);
  const bool shape_ok = (m.dim() == 2 || (m.dim() == 3 && m.size(0) == B)) && m.size(-1) == size && m.size(-2) == size;
  PF_CHECK(shape_ok, op, name, " must be [", size, ", ", size, "] or [B, ", size, ", ", size, "] with B = ", B,
           ", got ", m.sizes());
  PF_CHECK(m.scalar_type() == points.scalar_type(), op, "points and ", name, " must have the same dtype, got ",
           points.scalar_type(), " and ", m.scalar_type());
  PF_CHECK(m.device() == points.device(), op, "points and ", name, " must be on the same device, got ", points.device(),
           " and ", m.device());
}

}  // namespace

void check_project_points_inputs(const at::Tensor& points, const at::Tensor& intrinsics,
                                 const c10::optional<at::Tensor>& extrinsics, const c10::optional<at::Tensor>& lengths,
                                 int64_t height, int64_t width) {
  constexpr const char* op = "project_points";
  PF_CHECK(points.dim() == 3 && points.size(2) == 3, op, "points must be [B, N, 3], got ", points.sizes());
  PF_CHECK(points.scalar_type() == at::kFloat || points.scalar_type() == at::kDouble, op,
           "points must be float32 or float64, got ", points.scalar_type());
  check_camera_matrix(intrinsics, points, "intrinsics", 3);
  if (extrinsics.has_value()) check_camera_matrix(*extrinsics, points, "extrinsics", 4);
  check_lengths(lengths, op, "lengths", points.size(0), points.device());
  PF_CHECK_VALUE(height > 0 && width > 0, op, "image_size (H, W) must be positive, got (", height, ", ", width, ")");
}

void check_project_points_values_cpu(const at::Tensor& points, const at::Tensor& intrinsics,
                                     const c10::optional<at::Tensor>& extrinsics,
                                     const c10::optional<at::Tensor>& lengths) {
  constexpr const char* op = "project_points";
  check_lengths_values_cpu(lengths, op, "lengths", points.size(1), "N");
  if (!intrinsics.device().is_cpu()) return;
  const at::Tensor K = intrinsics.to(at::kDouble).reshape({-1, 9}).contiguous();
  const double* k = K.data_ptr<double>();
  for (int64_t b = 0; b < K.size(0); ++b, k += 9) {
    bool finite = true;
    double norm2 = 0.0;
    for (int i = 0; i < 9; ++i) {
      finite = finite && std::isfinite(k[i]);
      norm2 += k[i] * k[i];
    }
    PF_CHECK_VALUE(finite, op, "intrinsics must be finite, got a non-finite entry in matrix ", b);
    const double det =
        k[0] * (k[4] * k[8] - k[5] * k[7]) - k[1] * (k[3] * k[8] - k[5] * k[6]) + k[2] * (k[3] * k[7] - k[4] * k[6]);
    // Relative test (|det| against |K|^3), so it does not depend on the units of the grid.
    PF_CHECK_VALUE(std::abs(det) > 1e-12 * norm2 * std::sqrt(norm2), op,
                   "intrinsics must be invertible, got a singular matrix ", b, " (det = ", det, ")");
  }
  if (extrinsics.has_value()) {
    PF_CHECK_VALUE(at::isfinite(*extrinsics).all().item<bool>(), op, "extrinsics must be finite");
  }
}

void check_sparse_depth_inputs(const at::Tensor& pix, const at::Tensor& depth, int64_t height, int64_t width,
                               c10::string_view reduce) {
  constexpr const char* op = "sparse_depth";
  PF_CHECK(pix.dim() == 2, op, "pix must be [B, N], got ", pix.sizes());
  PF_CHECK(pix.scalar_type() == at::kLong, op, "pix must be int64, got ", pix.scalar_type());
  PF_CHECK(depth.sizes() == pix.sizes(), op, "depth must be [B, N] = ", pix.sizes(), " like pix, got ", depth.sizes());
  PF_CHECK(depth.scalar_type() == at::kFloat || depth.scalar_type() == at::kDouble, op,
           "depth must be float32 or float64, got ", depth.scalar_type());
  PF_CHECK(pix.device() == depth.device(), op, "pix and depth must be on the same device, got ", pix.device(), " and ",
           depth.device());
  PF_CHECK_VALUE(height > 0 && width > 0, op, "image_size (H, W) must be positive, got (", height, ", ", width, ")");
  PF_CHECK_VALUE(reduce == "min" || reduce == "mean", op, "reduce must be 'min' or 'mean', got '", reduce, "'");
}

ProjectPointsArgs project_points_args(const at::Tensor& points, const at::Tensor& intrinsics,
                                      const c10::optional<at::Tensor>& extrinsics,
                                      const c10::optional<at::Tensor>& lengths, int64_t height, int64_t width,
                                      c10::DeviceType backend) {
  check_project_points_inputs(points, intrinsics, extrinsics, lengths, height, width);
  TORCH_INTERNAL_ASSERT(points.device().type() == backend);
  if (backend == c10::DeviceType::CPU) check_project_points_values_cpu(points, intrinsics, extrinsics, lengths);
  const at::Tensor p = points.contiguous(), K = intrinsics.contiguous();
  const at::Tensor E = extrinsics.has_value() ? extrinsics->contiguous() : at::Tensor();
  const int64_t B = points.size(0), N = points.size(1);
  return ProjectPointsArgs{B,
                           N,
                           height,
                           width,
                           p,
                           K,
                           E,
                           lengths.has_value() ? lengths->contiguous() : at::Tensor(),
                           K.dim() == 3 ? 9 : 0,
                           E.defined() && E.dim() == 3 ? 16 : 0,
                           at::empty({B, N, 2}, p.options()),
                           at::empty({B, N}, p.options()),
                           at::empty({B, N}, p.options().dtype(at::kLong))};
}

SparseDepthArgs sparse_depth_args(const at::Tensor& pix, const at::Tensor& depth, int64_t height, int64_t width,
                                  c10::string_view reduce, c10::DeviceType backend) {
  check_sparse_depth_inputs(pix, depth, height, width, reduce);
  TORCH_INTERNAL_ASSERT(pix.device().type() == backend);
  const int64_t B = pix.size(0), P = height * width;
  if (backend == c10::DeviceType::CPU) check_pix_values_cpu(pix, "sparse_depth", P);
  const at::Tensor d = depth.contiguous();
  return SparseDepthArgs{B,
                         pix.size(1),
                         P,
                         reduce == "mean",
                         pix.contiguous(),
                         d,
                         at::empty({B, 1, height, width}, d.options()),
                         at::empty({B, 1, height, width}, d.options().dtype(at::kBool))};
}

}  // namespace pointfusion
