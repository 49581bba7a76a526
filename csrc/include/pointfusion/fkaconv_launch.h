// Launchers of the CUDA fkaconv kernels (csrc/cuda/fkaconv_kernel.cu). Raw pointers, sizes and a stream only,
// so the kernels compile with nvcc alone (docs/build.md, rule 1); the torch-facing glue is csrc/cuda/fkaconv_cuda.cpp.
// Argument meanings and shapes are those of the ops (include/pointfusion/ops.h); S = 16 kernel elements.
#pragma once

#include <cuda_runtime_api.h>

#include <cstdint>

namespace pointfusion {
namespace cuda {

constexpr int64_t kFkaS = 16;  // the kernel size the CUDA kernels are compiled for

// Pointers and sizes of one fkaconv kernel launch; unused pointers are nullptr.
template <typename T>
struct FkaArgs {
  const T* x = nullptr;          // [B, N, Cin]                 aggregate ops
  const T* u = nullptr;          // [B, M, K, 3]
  const T* w = nullptr;          // [B, M, K]
  const int64_t* idx = nullptr;  // [B, M, K], valid iff >= 0; x is read only for idx < N
  const T* fc1 = nullptr;        // [S, 3]                      backward ops
  const T* fc2 = nullptr;        // [S, 2S]                     backward ops
  const T* fc3 = nullptr;        // [S, 2S]                     aggregate backward
  const T* fc1t = nullptr;       // [3, S]   fc1 transposed
  const T* fc2t = nullptr;       // [2S, S]  fc2 transposed
  const T* fc3t = nullptr;       // [2S, S]  fc3 transposed     aggregate ops
  const T* norm1 = nullptr;      // [B, 3, S]
  const T* norm2 = nullptr;      // [B, 3, S]                   aggregate ops
  const T* grad_F = nullptr;     // [B, M, S, Cin]              aggregate backward
  const T* grad_mean = nullptr;  // [B, M, S]                   stats backward
  const T* grad_m2 = nullptr;    // [B, M, S]                   stats backward
  const T* mean = nullptr;       // [B, M, S] saved forward output, stats backward
  T* out_F = nullptr;            // [B, M, S, Cin]              aggregate forward
  T* out_mean = nullptr;         // [B, M, S]                   stats forward
  T* out_m2 = nullptr;           // [B, M, S]                   stats forward
  T* grad_u = nullptr;           // [B, M, K, 3]                backward ops
  T* grad_w = nullptr;           // [B, M, K]                   backward ops
  T* partial = nullptr;          // [B, ceil(M / rows_per_block), P] parameter-gradient partials, backward ops
  T* align = nullptr;            // [B, M, K, S] alignment weights A, written by the aggregate backward
  int64_t B = 0, M = 0, K = 0, N = 0, Cin = 0;
};

// Rows (support points) per block of a row kernel, given K and the device's opt-in shared memory per block
// (bytes): the backward ops write one row of partials per block of rows. 0 when K is too large to fit.
template <typename T>
int64_t fkaconv_rows_per_block(int64_t K, bool backward, bool aggregate, int64_t max_smem_bytes);

// Forward ops: stats (aggregate = false) writes out_mean/out_m2; aggregate writes out_F. Rows without a valid
// entry get zeros. rows_per_block from fkaconv_rows_per_block(K, false, aggregate, ...).
template <typename T>
cudaError_t fkaconv_forward_launch(const FkaArgs<T>& a, bool aggregate, int64_t rows_per_block, int64_t max_smem_bytes,
                                   cudaStream_t stream);

// Backward ops: writes grad_u, grad_w, the partials and (aggregate) align. rows_per_block from
// fkaconv_rows_per_block(K, true, aggregate, ...).
template <typename T>
cudaError_t fkaconv_backward_launch(const FkaArgs<T>& a, bool aggregate, int64_t rows_per_block, int64_t max_smem_bytes,
                                    cudaStream_t stream);

// grad_x[p, c] = sum over the entries e listed in order[offsets[p] : offsets[p + 1]] (p = b * N + n, entries in
// increasing flat index (b * M + m) * K + k) of sum_s align[e, s] * grad_F[e / K, s, c]. Deterministic.
//   align [B*M*K, S], grad_F [B*M, S, Cin], order [B*M*K] int64, offsets [B*N + 1] int64; out grad_x [B*N, Cin]
template <typename T>
cudaError_t fkaconv_grad_x_launch(const T* align, const T* grad_F, const int64_t* order, const int64_t* offsets,
                                  int64_t BN, int64_t K, int64_t Cin, T* grad_x, cudaStream_t stream);

}  // namespace cuda
}  // namespace pointfusion
