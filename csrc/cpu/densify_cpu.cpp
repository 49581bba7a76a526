// CPU kernel of pointfusion::densify and its registration. Per cloud, the valid points are bucketed into a uniform
// grid of cells (a stable counting sort, so each cell keeps its points in index order) with a table of cell counts
// for rectangle sums; then every pixel runs the exact ring search of densify_common.h, parallel over pixels.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <vector>

#include "pointfusion/checks.h"
#include "pointfusion/densify_common.h"
#include "pointfusion/ops.h"

namespace pointfusion {
namespace {

template <typename T, int S>
void densify_cpu_impl(const T* uv,              // [B, N, 2]
                      const T* depth,           // [B, N]
                      const int64_t* lengths,   // [B] or nullptr
                      int64_t B, int64_t N, int64_t H, int64_t W, T power,
                      T* dense,                 // [B, H * W]
                      T* distance) {            // [B, H * W]
  const int64_t cs = densify_cell_size(H, W, N);
  const int64_t GW = (W + cs - 1) / cs, GH = (H + cs - 1) / cs, cells = GW * GH, ccount = (GW + 1) * (GH + 1);
  std::vector<T> su(B * N), sv(B * N), sz(B * N);
  std::vector<int64_t> sidx(B * N), cell_start(B * (cells + 1)), counts(B * ccount), cell_of(B * N);
  // ---- the grids, one cloud at a time (parallel over clouds)
  at::parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) {
      const int64_t len = lengths == nullptr ? N : lengths[b];
      int64_t* start = cell_start.data() + b * (cells + 1);
      int64_t* cnt = counts.data() + b * ccount;
      int64_t* cell = cell_of.data() + b * N;
      std::fill(start, start + cells + 1, int64_t(0));
      for (int64_t n = 0; n < N; ++n) {
        const T u = uv[(b * N + n) * 2], v = uv[(b * N + n) * 2 + 1], z = depth[b * N + n];
        if (n < len && densify_point_valid(u, v, z, H, W)) {
          cell[n] = densify_cell(double(v), cs, GH) * GW + densify_cell(double(u), cs, GW);
          ++start[cell[n] + 1];
        } else {
          cell[n] = -1;
        }
      }
      // counts[y][x] = points in the cells < x, < y (row y, column x of a (GH + 1) x (GW + 1) table)
      std::fill(cnt, cnt + ccount, int64_t(0));
      for (int64_t y = 0; y < GH; ++y)
        for (int64_t x = 0; x < GW; ++x)
          cnt[(y + 1) * (GW + 1) + x + 1] = start[y * GW + x + 1] + cnt[y * (GW + 1) + x + 1] +
                                            cnt[(y + 1) * (GW + 1) + x] - cnt[y * (GW + 1) + x];
      start[0] = b * N;
      for (int64_t c = 0; c < cells; ++c) start[c + 1] += start[c];
      std::vector<int64_t> cursor(start, start + cells);
      for (int64_t n = 0; n < N; ++n) {
        if (cell[n] < 0) continue;
        const int64_t p = cursor[cell[n]]++;
        su[p] = uv[(b * N + n) * 2];
        sv[p] = uv[(b * N + n) * 2 + 1];
        sz[p] = depth[b * N + n];
        sidx[p] = n;
      }
    }
  });
  // ---- every pixel (parallel over pixels of all clouds)
  const int64_t P = H * W;
  at::parallel_for(0, B * P, 256, [&](int64_t begin, int64_t end) {
    for (int64_t k = begin; k < end; ++k) {
      const int64_t b = k / P, p = k - b * P;
      const DensifyGrid<T> g{su.data(), sv.data(), sz.data(), sidx.data(), cell_start.data() + b * (cells + 1),
                             counts.data() + b * ccount, GW, GH, cs};
      densify_pixel<T, S>(g, p / W, p % W, power, dense + k, distance + k);
    }
  });
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> densify_cpu(const at::Tensor& uv, const at::Tensor& depth,
                                               const c10::optional<at::Tensor>& lengths, int64_t height,
                                               int64_t width, int64_t sectors, double power) {
  check_densify_inputs(uv, depth, lengths, height, width, sectors, power);
  TORCH_INTERNAL_ASSERT(uv.device().is_cpu());
  check_lengths_values_cpu(lengths, "densify", "lengths", uv.size(1), "N");
  const int64_t B = uv.size(0), N = uv.size(1);
  const at::ScalarType in_type = uv.scalar_type();
  const at::ScalarType compute_type = in_type == at::kDouble ? at::kDouble : at::kFloat;
  const at::Tensor u = uv.to(compute_type).contiguous();
  const at::Tensor d = depth.to(compute_type).contiguous();
  const at::Tensor L = lengths.has_value() ? lengths->contiguous() : at::Tensor();
  at::Tensor dense = at::empty({B, 1, height, width}, u.options());
  at::Tensor distance = at::empty({B, 1, height, width}, u.options());
  if (B > 0) {
    AT_DISPATCH_FLOATING_TYPES(compute_type, "pointfusion::densify_cpu", [&] {
      const scalar_t pw = scalar_t(power);
      const int64_t* lp = L.defined() ? L.data_ptr<int64_t>() : nullptr;
      auto run = [&](auto sectors_c) {
        constexpr int S = decltype(sectors_c)::value;
        densify_cpu_impl<scalar_t, S>(u.data_ptr<scalar_t>(), d.data_ptr<scalar_t>(), lp, B, N, height, width, pw,
                                      dense.data_ptr<scalar_t>(), distance.data_ptr<scalar_t>());
      };
      if (sectors == 1) run(std::integral_constant<int, 1>());
      else if (sectors == 4) run(std::integral_constant<int, 4>());
      else run(std::integral_constant<int, 8>());
    });
  }
  if (in_type != compute_type) return {dense.to(in_type), distance.to(in_type)};
  return {dense, distance};
}

TORCH_LIBRARY_IMPL(pointfusion, CPU, m) { m.impl("densify", &densify_cpu); }

}  // namespace pointfusion
