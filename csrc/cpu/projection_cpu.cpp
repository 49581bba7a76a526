// CPU kernels of pointfusion::project_points and pointfusion::sparse_depth, and their registration.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <limits>
#include <vector>

#include "pointfusion/ops.h"
#include "pointfusion/projection_args.h"
#include "pointfusion/projection_common.h"
#include "pointfusion/scatter_common.h"

namespace pointfusion {
namespace {

// Parallel over points; each point is independent (projection_common.h holds the maths).
template <typename T>
void project_points_cpu_impl(const T* points,      // [B, N, 3]
                             const T* K,           // [B or 1, 3, 3]
                             int64_t k_stride,     // 9, or 0 when one K serves every batch
                             const T* E,           // [B or 1, 4, 4] or nullptr
                             int64_t e_stride,     // 16 or 0
                             const int64_t* lengths,  // [B] or nullptr
                             int64_t B, int64_t N, int64_t H, int64_t W,
                             int64_t* pix,         // [B, N]
                             T* uv,                // [B, N, 2]
                             T* depth) {           // [B, N]
  at::parallel_for(0, B * N, 4096, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      const int64_t b = i / N, n = i % N;
      project_one(points + i * 3, lengths == nullptr || n < lengths[b], K + b * k_stride,
                  E == nullptr ? nullptr : E + b * e_stride, H, W, pix + i, uv + 2 * i, depth + i);
    }
  });
}

// Parallel over batches; within one, points in increasing index. "min": a z-buffer (strict `<`, so the first
// of equal depths stays; the value is the same either way). "mean": sum and count, then divide.
template <typename T>
void sparse_depth_cpu_impl(const int64_t* pix,  // [B, N]
                           const T* depth,      // [B, N]
                           int64_t B, int64_t N, int64_t P, bool mean,
                           T* depth_map,        // [B, P]
                           bool* mask) {        // [B, P]
  at::parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
    std::vector<int64_t> count(mean ? P : 0);
    for (int64_t b = b0; b < b1; ++b) {
      T* out = depth_map + b * P;
      bool* m = mask + b * P;
      std::fill(out, out + P, mean ? T(0) : std::numeric_limits<T>::infinity());
      std::fill(count.begin(), count.end(), int64_t(0));
      for (int64_t n = 0; n < N; ++n) {
        const int64_t p = checked_pix(pix[b * N + n], P);
        const T d = depth[b * N + n];
        if (p < 0 || !depth_ok(d)) continue;
        if (mean) {
          out[p] += d;
          ++count[p];
        } else if (d < out[p]) {
          out[p] = d;
        }
      }
      for (int64_t p = 0; p < P; ++p) {
        m[p] = mean ? count[p] > 0 : out[p] < std::numeric_limits<T>::infinity();
        out[p] = !m[p] ? T(0) : (mean ? out[p] / T(count[p]) : out[p]);
      }
    }
  });
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor> project_points_cpu(const at::Tensor& points,
                                                                  const at::Tensor& intrinsics,
                                                                  const c10::optional<at::Tensor>& extrinsics,
                                                                  const c10::optional<at::Tensor>& lengths,
                                                                  int64_t height, int64_t width) {
  const ProjectPointsArgs a =
      project_points_args(points, intrinsics, extrinsics, lengths, height, width, c10::DeviceType::CPU);
  if (a.B * a.N == 0) return {a.uv, a.depth, a.pix};
  AT_DISPATCH_FLOATING_TYPES(a.points.scalar_type(), "pointfusion::project_points_cpu", [&] {
    project_points_cpu_impl<scalar_t>(a.points.data_ptr<scalar_t>(), a.K.data_ptr<scalar_t>(), a.k_stride,
                                      a.E_ptr<scalar_t>(), a.e_stride, a.lengths_ptr(), a.B, a.N, height, width,
                                      a.pix.data_ptr<int64_t>(), a.uv.data_ptr<scalar_t>(),
                                      a.depth.data_ptr<scalar_t>());
  });
  return {a.uv, a.depth, a.pix};
}

std::tuple<at::Tensor, at::Tensor> sparse_depth_cpu(const at::Tensor& pix, const at::Tensor& depth, int64_t height,
                                                    int64_t width, c10::string_view reduce) {
  const SparseDepthArgs a = sparse_depth_args(pix, depth, height, width, reduce, c10::DeviceType::CPU);
  if (a.B == 0) return {a.depth_map, a.mask};
  AT_DISPATCH_FLOATING_TYPES(a.depth.scalar_type(), "pointfusion::sparse_depth_cpu", [&] {
    sparse_depth_cpu_impl<scalar_t>(a.pix.data_ptr<int64_t>(), a.depth.data_ptr<scalar_t>(), a.B, a.N, a.P, a.mean,
                                    a.depth_map.data_ptr<scalar_t>(), a.mask.data_ptr<bool>());
  });
  return {a.depth_map, a.mask};
}

TORCH_LIBRARY_IMPL(pointfusion, CPU, m) {
  m.impl("project_points", &project_points_cpu);
  m.impl("sparse_depth", &sparse_depth_cpu);
}

}  // namespace pointfusion
