// Launchers of the CUDA fkaconv kernels (csrc/cuda/fkaconv_kernel.cu). Raw pointers, sizes and a stream only,
// so the kernels compile with nvcc alone (docs/build.md, rule 1); the torch-facing glue is csrc/cuda/fkaconv_cuda.cpp.
// Argument meanings and shapes are those of the ops (include/pointfusion/ops.h); S = 16 kernel elements. The
// pointer struct FkaKernelArgs, shared with the CPU kernels, is in fkaconv_common.h.
#pragma once

#include <cuda_runtime_api.h>

#include <cstdint>

#include "pointfusion/fkaconv_common.h"

namespace pointfusion {
namespace cuda {

constexpr int64_t kFkaS = 16;  // the kernel size the CUDA kernels are compiled for

// Rows (support points) per block of a row kernel, given K and the device's opt-in shared memory per block
// (bytes): the backward ops write one row of partials per block of rows. 0 when K is too large to fit.
template <typename T>
int64_t fkaconv_rows_per_block(int64_t K, bool backward, bool aggregate, int64_t max_smem_bytes);

// Forward ops: stats (aggregate = false) writes out_mean/out_m2; aggregate writes out_F. Rows without a valid
// entry get zeros. rows_per_block from fkaconv_rows_per_block(K, false, aggregate, ...).
template <typename T>
cudaError_t fkaconv_forward_launch(const FkaKernelArgs<T>& a, bool aggregate, int64_t rows_per_block,
                                   int64_t max_smem_bytes, cudaStream_t stream);

// Backward ops: writes grad_u, grad_w, the partials and (aggregate) align. rows_per_block from
// fkaconv_rows_per_block(K, true, aggregate, ...).
template <typename T>
cudaError_t fkaconv_backward_launch(const FkaKernelArgs<T>& a, bool aggregate, int64_t rows_per_block,
                                    int64_t max_smem_bytes, cudaStream_t stream);

// grad_x[p, c] = sum over the entries e listed in order[offsets[p] : offsets[p + 1]] (p = b * N + n, entries in
// increasing flat index (b * M + m) * K + k) of sum_s align[e, s] * grad_F[e / K, s, c]. Deterministic.
//   align [B*M*K, S], grad_F [B*M, S, Cin], order [B*M*K] int64, offsets [B*N + 1] int64; out grad_x [B*N, Cin]
template <typename T>
cudaError_t fkaconv_grad_x_launch(const T* align, const T* grad_F, const int64_t* order, const int64_t* offsets,
                                  int64_t BN, int64_t K, int64_t Cin, T* grad_x, cudaStream_t stream);

}  // namespace cuda
}  // namespace pointfusion
