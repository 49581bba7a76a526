// Launchers of the CUDA projection and z-buffer kernels (csrc/cuda/projection_kernel.cu). Raw pointers, sizes
// and a stream only, so the kernels compile with nvcc alone (docs/build.md, rule 1); the torch-facing glue is
// csrc/cuda/projection_cuda.cpp. Every launcher fully writes its outputs and returns the launch status.
#pragma once

#include <cuda_runtime_api.h>

#include <cstdint>

namespace pointfusion {
namespace cuda {

// Projects padded clouds into an H x W grid (maths and pixel rule in projection_common.h); one thread per point.
//   points      [B, N, 3] contiguous
//   intrinsics  [B, 3, 3] (k_stride = 9) or [3, 3] (k_stride = 0), row-major
//   extrinsics  [B, 4, 4] (e_stride = 16) or [4, 4] (e_stride = 0), row-major, or nullptr (camera frame)
//   lengths     [B] int64 or nullptr (= all N); values are clamped to [0, N]
//   pix         [B, N] int64: flat pixel index, -1 = padding, non-finite, z <= 0 or outside the grid
//   uv          [B, N, 2]: (u, v) of every valid point, 0 for padding and non-finite points
//   depth       [B, N]: camera-frame z of every valid point, 0 for padding and non-finite points
template <typename T>
cudaError_t project_points_launch(const T* points, const T* intrinsics, int64_t k_stride, const T* extrinsics,
                                  int64_t e_stride, const int64_t* lengths, int64_t B, int64_t N, int64_t H, int64_t W,
                                  int64_t* pix, T* uv, T* depth, cudaStream_t stream);

// Z-buffer: the smallest depth per pixel. Deterministic: an integer atomicMin on the depth's bits (the bits of
// positive floats order like the floats), then one pass that turns the bits back into depths.
//   pix        [B, N] int64; values outside [0, P) mean "no pixel"
//   depth      [B, N]; entries that are not finite and > 0 are ignored
//   depth_map  [B, P]: the minimum depth, 0 for an empty pixel (also the scratch of the running minimum)
//   mask       [B, P] bool: true where a point landed
template <typename T>
cudaError_t sparse_depth_min_launch(const int64_t* pix, const T* depth, int64_t B, int64_t N, int64_t P, T* depth_map,
                                    bool* mask, cudaStream_t stream);

}  // namespace cuda
}  // namespace pointfusion
