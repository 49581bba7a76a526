// Launchers of the CUDA scatter/gather kernels (csrc/cuda/scatter_kernel.cu). Raw pointers, sizes and a stream
// only, so the kernels compile with nvcc alone (docs/build.md, rule 1); the torch-facing glue is
// csrc/cuda/scatter_cuda.cpp. Every launcher fully writes its outputs and returns the launch status.
//
// T is float, double, __half or __nv_bfloat16; half types accumulate in float. pix is [B, N] int64 and any value
// outside [0, P) means "no pixel" (P = H * W). Images are [B, C, P] with element (b, c, p) at
// b * sB + c * sC + p * sP (see image_view.h).
#pragma once

#include <cuda_bf16.h>
#include <cuda_fp16.h>
#include <cuda_runtime_api.h>

#include <cstddef>
#include <cstdint>

#include "pointfusion/scatter_common.h"

namespace pointfusion {
namespace cuda {

// The points of every pixel, from a stable radix sort of the flat point indices by (batch, pixel): the points
// of pixel (b, p) are order[begin[b * P + p] : end[b * P + p]], in increasing point index (begin == end: none).
// This is what makes the forward scatters deterministic without float atomics.
struct PixelSegments {
  const int32_t* order;  // [B * N] flat point indices b * N + n; dropped points sort last
  const int32_t* begin;  // [B * P]
  const int32_t* end;    // [B * P]
};

// Scratch bytes pixel_segments_build needs for these sizes (sort buffers, cub's temp storage, begin/end).
size_t pixel_segments_scratch_bytes(int64_t B, int64_t N, int64_t P);

// Builds the segments of pix in scratch (256-byte aligned, pixel_segments_scratch_bytes(B, N, P) bytes); fills
// *segments with pointers into it. Needs 0 < B * N < 2^31 and B * P < 2^32 - 1 (the glue checks).
cudaError_t pixel_segments_build(const int64_t* pix, int64_t B, int64_t N, int64_t P, void* scratch,
                                 size_t scratch_bytes, PixelSegments* segments, cudaStream_t stream);

// counts [B, P] int32: points per pixel (integer atomics, hence deterministic).
cudaError_t pixel_counts_launch(const int64_t* pix, int64_t B, int64_t N, int64_t P, int32_t* counts,
                                cudaStream_t stream);

// out [B, C, P] contiguous: reduce ("sum", "mean", "max") of features [B, C, N] over each pixel's points in
// index order; 0 for an empty pixel. One thread per (batch, group of channels, pixel).
template <typename T>
cudaError_t scatter_launch(const T* features, const PixelSegments& segments, int64_t B, int64_t C, int64_t N, int64_t P,
                           Reduce reduce, T* out, cudaStream_t stream);

// out [B, C, N] contiguous: image at the points' pixels, divided by counts[b * P + p] when counts is not null,
// 0 where there is no pixel. channels_fastest walks c fastest (coalesced reads of a channels-last image).
template <typename T>
cudaError_t gather_launch(const T* image, int64_t sB, int64_t sC, int64_t sP, bool channels_fastest, const int64_t* pix,
                          const int32_t* counts, int64_t B, int64_t C, int64_t N, int64_t P, T* out,
                          cudaStream_t stream);

// Gradient of the "max" scatter: grad_features [B, C, N] contiguous gets, for every point equal to its pixel's
// maximum out [B, C, P], grad (strided image) / (number of such points), and 0 elsewhere.
template <typename T>
cudaError_t scatter_max_backward_launch(const T* grad, int64_t sB, int64_t sC, int64_t sP, const T* features,
                                        const T* out, const PixelSegments& segments, int64_t B, int64_t C, int64_t N,
                                        int64_t P, T* grad_features, cudaStream_t stream);

// Gradient of gather_from_image with float atomics (fast, not deterministic): acc [B, C, P] (A = float, or
// double for T = double) = sum of grad_out [B, C, N] contiguous over each pixel's points.
template <typename T, typename A>
cudaError_t gather_backward_atomic_launch(const T* grad_out, const int64_t* pix, int64_t B, int64_t C, int64_t N,
                                          int64_t P, A* acc, cudaStream_t stream);

}  // namespace cuda
}  // namespace pointfusion
