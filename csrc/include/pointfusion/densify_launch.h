// Launchers of the CUDA dense fill kernels (csrc/cuda/densify_kernel.cu). Raw pointers, sizes and a stream only,
// so the kernels compile with nvcc alone (docs/build.md, rule 1); the torch-facing glue, which sorts the points into
// their cells with ATen, is csrc/cuda/densify_cuda.cpp. Every launcher fully writes its outputs and returns the
// launch status.
#pragma once

#include <cuda_runtime_api.h>

#include <cstdint>

namespace pointfusion {
namespace cuda {

// Grid key of every point, one thread per point: b * GW * GH + cell (row-major cell of densify_common.h) for a
// valid point, B * GW * GH (sorts after every cell) for padding and invalid points.
//   uv [B, N, 2], depth [B, N]; lengths [B] int64 or nullptr (= all N; values are clamped to [0, N])
//   keys [B, N] int64
template <typename T>
cudaError_t densify_keys_launch(const T* uv, const T* depth, const int64_t* lengths, int64_t B, int64_t N, int64_t H,
                                int64_t W, int64_t cs, int64_t GW, int64_t GH, int64_t* keys, cudaStream_t stream);

// The fill, one thread per pixel (densify_pixel of densify_common.h).
//   su, sv, sz  [B * N] the points' u, v, depth sorted by key, stably (only the valid ones are read)
//   cell_start  [B * GW * GH + 1] int64: the sorted points of global cell c are [cell_start[c], cell_start[c + 1])
//   counts      [B, GH + 1, GW + 1] int64: points of cloud b in the cells < x, < y
//   sectors     1, 4 or 8
//   dense, distance  [B, H, W]
template <typename T>
cudaError_t densify_pixels_launch(const T* su, const T* sv, const T* sz, const int64_t* cell_start,
                                  const int64_t* counts, int64_t B, int64_t H, int64_t W, int64_t cs, int64_t GW,
                                  int64_t GH, int sectors, T power, T* dense, T* distance, cudaStream_t stream);

}  // namespace cuda
}  // namespace pointfusion
