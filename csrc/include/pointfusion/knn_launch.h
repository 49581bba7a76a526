// Launchers of the CUDA kNN kernels (csrc/cuda/knn_kernel.cu). Raw pointers, sizes and a stream only, so the
// kernels compile with nvcc alone (docs/build.md, rule 1); the torch-facing glue is csrc/cuda/knn_cuda.cpp.
#pragma once

#include <cuda_runtime_api.h>

#include <cstdint>

namespace pointfusion {
namespace cuda {

// Number of point-range chunks the launcher will split each cloud into for this problem (1 = no split), and
// so how large the scratch buffers must be: scratch_dist/scratch_idx hold chunks * B * M * k entries each.
int64_t knn_num_chunks(int64_t B, int64_t M, int64_t N, int64_t k, int num_sms);

// Exact kNN of padded, variable-length clouds.
//   queries         [B, M, D] contiguous
//   points          [B, N, D] contiguous
//   queries_lengths [B] int64 or nullptr (= all M); values are clamped to [0, M]
//   points_lengths  [B] int64 or nullptr (= all N); values are clamped to [0, N]
//   out_dist        [B, M, k] squared distances, ascending, +inf where out_idx is -1
//   out_idx         [B, M, k] int64 indices into the cloud's points, -1 = fewer than k valid points
//   scratch_dist    chunks * B * M * k scalars, scratch_idx chunks * B * M * k int32 (unused if chunks == 1)
// Points or queries with a non-finite coordinate are invalid: never neighbours; an invalid query gets -1/inf.
template <typename T>
cudaError_t knn_launch(const T* queries, const T* points, const int64_t* queries_lengths, const int64_t* points_lengths,
                       int64_t B, int64_t M, int64_t N, int64_t D, int64_t k, int64_t chunks, T* out_dist,
                       int64_t* out_idx, T* scratch_dist, int32_t* scratch_idx, cudaStream_t stream);

}  // namespace cuda
}  // namespace pointfusion
