// CUDA kernels of pointfusion::densify. Only CUDA headers and csrc/include here (docs/build.md, rule 1); the torch glue
// (which sorts the points into their grid cells with ATen) is densify_cuda.cpp. The point rule, the grid and the
// per-pixel search are shared with the CPU kernel through densify_common.h, so both choose the same points and sum
// them in the same order.
//
// Why a grid search per pixel thread and not a brute force over the points through shared memory: the brute force
// costs H * W * N per image (228x304 with 100k points: 7e9 pairs, milliseconds per image), the grid search about
// H * W * (a few cells) at every N, and neighbouring threads (neighbouring pixels of a row) walk the same cells,
// so their reads coalesce and hit L1.
#include <cuda_runtime.h>

#include <cstdint>

#include "pointfusion/densify_common.h"
#include "pointfusion/densify_launch.h"

namespace pointfusion {
namespace cuda {
namespace {

constexpr int kThreads = 256;

unsigned num_blocks(int64_t work) { return grid_stride_blocks(work, kThreads); }

template <typename T>
__global__ void densify_keys_kernel(const T* __restrict__ uv, const T* __restrict__ depth,
                                    const int64_t* __restrict__ lengths, int64_t B, int64_t N, int64_t H, int64_t W,
                                    int64_t cs, int64_t GW, int64_t GH, int64_t* __restrict__ keys) {
  const int64_t cells = GW * GH;
  for (int64_t k = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; k < B * N; k += int64_t(gridDim.x) * blockDim.x) {
    const int64_t b = k / N, n = k - b * N;
    int64_t len = lengths == nullptr ? N : lengths[b];
    len = len < 0 ? 0 : (len > N ? N : len);
    const T u = uv[2 * k], v = uv[2 * k + 1], z = depth[k];
    keys[k] = n < len && densify_point_valid(u, v, z, H, W)
                  ? b * cells + densify_cell(double(v), cs, GH) * GW + densify_cell(double(u), cs, GW)
                  : B * cells;
  }
}

// At least one block per SM: without the minimum, ptxas (CUDA 13, sm_90) caps float sectors=4 at 80 registers and
// spills the per-sector state; with it no variant spills (float: 80-128 registers, double: 84-166).
template <typename T, int S>
__global__ void __launch_bounds__(kThreads, 1)
    densify_pixels_kernel(const T* __restrict__ su, const T* __restrict__ sv, const T* __restrict__ sz,
                          const int64_t* __restrict__ cell_start, const int64_t* __restrict__ counts, int64_t B,
                          int64_t H, int64_t W, int64_t cs, int64_t GW, int64_t GH, T power, T* __restrict__ dense,
                          T* __restrict__ distance) {
  const int64_t P = H * W, cells = GW * GH, ccount = (GW + 1) * (GH + 1);
  for (int64_t k = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; k < B * P; k += int64_t(gridDim.x) * blockDim.x) {
    const int64_t b = k / P, p = k - b * P;
    const DensifyGrid<T> g{su, sv, sz, cell_start + b * cells, counts + b * ccount, GW, GH, cs};
    densify_pixel<T, S>(g, p / W, p - (p / W) * W, power, dense + k, distance + k);
  }
}

}  // namespace

template <typename T>
cudaError_t densify_keys_launch(const T* uv, const T* depth, const int64_t* lengths, int64_t B, int64_t N, int64_t H,
                                int64_t W, int64_t cs, int64_t GW, int64_t GH, int64_t* keys, cudaStream_t stream) {
  if (B * N == 0) return cudaSuccess;
  densify_keys_kernel<T><<<num_blocks(B * N), kThreads, 0, stream>>>(uv, depth, lengths, B, N, H, W, cs, GW, GH, keys);
  return cudaGetLastError();
}

template <typename T>
cudaError_t densify_pixels_launch(const T* su, const T* sv, const T* sz, const int64_t* cell_start,
                                  const int64_t* counts, int64_t B, int64_t H, int64_t W, int64_t cs, int64_t GW,
                                  int64_t GH, int sectors, T power, T* dense, T* distance, cudaStream_t stream) {
  const int64_t work = B * H * W;
  if (work == 0) return cudaSuccess;
  const unsigned blocks = num_blocks(work);
  if (sectors == 1) {
    densify_pixels_kernel<T, 1>
        <<<blocks, kThreads, 0, stream>>>(su, sv, sz, cell_start, counts, B, H, W, cs, GW, GH, power, dense, distance);
  } else if (sectors == 4) {
    densify_pixels_kernel<T, 4>
        <<<blocks, kThreads, 0, stream>>>(su, sv, sz, cell_start, counts, B, H, W, cs, GW, GH, power, dense, distance);
  } else if (sectors == 8) {
    densify_pixels_kernel<T, 8>
        <<<blocks, kThreads, 0, stream>>>(su, sv, sz, cell_start, counts, B, H, W, cs, GW, GH, power, dense, distance);
  } else {
    return cudaErrorInvalidValue;
  }
  return cudaGetLastError();
}

#define PF_INSTANTIATE(T)                                                                                              \
  template cudaError_t densify_keys_launch<T>(const T*, const T*, const int64_t*, int64_t, int64_t, int64_t, int64_t,  \
                                              int64_t, int64_t, int64_t, int64_t*, cudaStream_t);                      \
  template cudaError_t densify_pixels_launch<T>(const T*, const T*, const T*, const int64_t*, const int64_t*, int64_t, \
                                                int64_t, int64_t, int64_t, int64_t, int64_t, int, T, T*, T*,           \
                                                cudaStream_t);
PF_INSTANTIATE(float)
PF_INSTANTIATE(double)
#undef PF_INSTANTIATE

}  // namespace cuda
}  // namespace pointfusion
