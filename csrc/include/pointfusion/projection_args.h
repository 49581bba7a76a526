// Host-side preparation of pointfusion::project_points and pointfusion::sparse_depth shared by their CPU glue
// (csrc/cpu/projection_cpu.cpp) and CUDA glue (csrc/cuda/projection_cuda.cpp): the input checks, the CPU value
// checks, the contiguous inputs and the outputs. Torch headers, no CUDA: each backend adds only what is its own
// (device guard, stream, the kernels).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/DeviceType.h>
#include <c10/util/string_view.h>

namespace pointfusion {

struct ProjectPointsArgs {
  int64_t B, N, height, width;
  at::Tensor points;                  // [B, N, 3] contiguous
  at::Tensor K;                       // [B or 1, 3, 3] contiguous
  at::Tensor E;                       // [B or 1, 4, 4] contiguous, or undefined
  at::Tensor lengths;                 // [B] int64 contiguous, or undefined
  int64_t k_stride, e_stride;         // 9 / 16 per batch, 0 when one matrix serves every batch
  at::Tensor uv, depth, pix;          // [B, N, 2], [B, N] dtype of points, [B, N] int64: uninitialised

  template <typename T> const T* E_ptr() const { return E.defined() ? E.template data_ptr<T>() : nullptr; }
  const int64_t* lengths_ptr() const { return lengths.defined() ? lengths.data_ptr<int64_t>() : nullptr; }
};

// check_project_points_inputs, the dispatch assertion (inputs on `backend`), on the CPU
// check_project_points_values_cpu, then the arguments. Defined in csrc/projection.cpp.
ProjectPointsArgs project_points_args(const at::Tensor& points, const at::Tensor& intrinsics,
                                      const c10::optional<at::Tensor>& extrinsics,
                                      const c10::optional<at::Tensor>& lengths, int64_t height, int64_t width,
                                      c10::DeviceType backend);

struct SparseDepthArgs {
  int64_t B, N, P;                    // P = H * W
  bool mean;                          // reduce == "mean" (else "min")
  at::Tensor pix, depth;              // [B, N] contiguous
  at::Tensor depth_map, mask;         // [B, 1, H, W] dtype of depth / bool: uninitialised
};

// check_sparse_depth_inputs, the dispatch assertion, on the CPU the pix values, then the arguments.
SparseDepthArgs sparse_depth_args(const at::Tensor& pix, const at::Tensor& depth, int64_t height, int64_t width,
                                  c10::string_view reduce, c10::DeviceType backend);

}  // namespace pointfusion
