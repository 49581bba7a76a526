// CPU kernel of pointfusion::densify and its registration. Per cloud, the valid points are bucketed into a uniform
// grid of cells (a stable counting sort, so each cell keeps its points in index order: the order of the CUDA glue's
// stable sort, so both backends visit, and sum, a pixel's points in the same order) with a table of cell counts for
// rectangle sums; then every pixel runs the exact ring search of densify_common.h, parallel over pixels.
//
// Threads: at::parallel_for runs serially in this extension (it is built without -fopenmp, and ATen's OpenMP
// backend compiles its parallel region only under _OPENMP), so the work is spread with parallel_chunks below over
// ATen's inter-op thread pool, with at most at::get_num_threads() workers (torch.set_num_threads applies).
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <vector>

#include "pointfusion/densify_args.h"
#include "pointfusion/densify_common.h"
#include "pointfusion/ops.h"

namespace pointfusion {
namespace {

struct ChunkState {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> finished{0};
  std::mutex mutex;
  std::condition_variable cv;
};

// f(begin, end) over [0, n) in chunks of `chunk`, on the calling thread and up to at::get_num_threads() - 1 tasks
// of ATen's inter-op pool, claiming chunks from a shared counter. The caller waits for the chunks, not for the
// tasks: a task that starts late finds no chunk left and returns without touching f (so a busy pool can neither
// deadlock the call nor outlive its data). Each element is written by exactly one chunk: deterministic.
template <typename F>
void parallel_chunks(int64_t n, int64_t chunk, const F& f) {
  if (n <= 0) return;
  const int64_t chunks = (n + chunk - 1) / chunk;
  const int64_t workers = std::min<int64_t>(at::get_num_threads(), chunks);
  if (workers <= 1 || at::in_parallel_region()) {
    f(0, n);
    return;
  }
  auto state = std::make_shared<ChunkState>();
  const std::function<void(int64_t)> body = [&f, n, chunk](int64_t c) { f(c * chunk, std::min(n, (c + 1) * chunk)); };
  const std::function<void(int64_t)>* bodyp = &body;
  auto work = [state, chunks, bodyp]() {
    for (;;) {
      const int64_t c = state->next.fetch_add(1);
      if (c >= chunks) return;
      (*bodyp)(c);
      if (state->finished.fetch_add(1) + 1 == chunks) {
        std::lock_guard<std::mutex> lock(state->mutex);
        state->cv.notify_all();
      }
    }
  };
  for (int64_t w = 1; w < workers; ++w) at::launch(work);
  work();
  std::unique_lock<std::mutex> lock(state->mutex);
  state->cv.wait(lock, [&] { return state->finished.load() == chunks; });
}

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
  std::vector<int64_t> cell_start(B * (cells + 1)), counts(B * ccount), cell_of(B * N);
  // ---- the grids, one cloud at a time (parallel over clouds)
  parallel_chunks(B, 1, [&](int64_t b0, int64_t b1) {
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
          cnt[(y + 1) * (GW + 1) + x + 1] =
              start[y * GW + x + 1] + cnt[y * (GW + 1) + x + 1] + cnt[(y + 1) * (GW + 1) + x] - cnt[y * (GW + 1) + x];
      start[0] = b * N;
      for (int64_t c = 0; c < cells; ++c) start[c + 1] += start[c];
      std::vector<int64_t> cursor(start, start + cells);
      for (int64_t n = 0; n < N; ++n) {
        if (cell[n] < 0) continue;
        const int64_t p = cursor[cell[n]]++;
        su[p] = uv[(b * N + n) * 2];
        sv[p] = uv[(b * N + n) * 2 + 1];
        sz[p] = depth[b * N + n];
      }
    }
  });
  // ---- every pixel (parallel over rows of pixels of all clouds; a chunk is ~7 rows of a 228x304 image)
  const int64_t P = H * W;
  parallel_chunks(B * P, 2048, [&](int64_t begin, int64_t end) {
    for (int64_t k = begin; k < end; ++k) {
      const int64_t b = k / P, p = k - b * P;
      const DensifyGrid<T> g{
          su.data(), sv.data(), sz.data(), cell_start.data() + b * (cells + 1), counts.data() + b * ccount, GW, GH, cs};
      densify_pixel<T, S>(g, p / W, p % W, power, dense + k, distance + k);
    }
  });
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> densify_cpu(const at::Tensor& uv, const at::Tensor& depth,
                                               const c10::optional<at::Tensor>& lengths, int64_t height, int64_t width,
                                               int64_t sectors, double power) {
  const DensifyArgs a = densify_args(uv, depth, lengths, height, width, sectors, power, c10::DeviceType::CPU);
  if (a.B > 0) {
    AT_DISPATCH_FLOATING_TYPES(a.compute_type, "pointfusion::densify_cpu", [&] {
      const scalar_t pw = scalar_t(power);
      auto run = [&](auto sectors_c) {
        constexpr int S = decltype(sectors_c)::value;
        densify_cpu_impl<scalar_t, S>(a.uv.data_ptr<scalar_t>(), a.depth.data_ptr<scalar_t>(), a.lengths_ptr(), a.B,
                                      a.N, height, width, pw, a.dense.data_ptr<scalar_t>(),
                                      a.distance.data_ptr<scalar_t>());
      };
      if (sectors == 1) run(std::integral_constant<int, 1>());
      else if (sectors == 4) run(std::integral_constant<int, 4>());
      else run(std::integral_constant<int, 8>());
    });
  }
  return a.result();
}

TORCH_LIBRARY_IMPL(pointfusion, CPU, m) { m.impl("densify", &densify_cpu); }

}  // namespace pointfusion
