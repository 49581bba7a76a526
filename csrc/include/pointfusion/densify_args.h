// Host-side preparation of pointfusion::densify shared by its CPU glue (csrc/cpu/densify_cpu.cpp) and CUDA glue
// (csrc/cuda/densify_cuda.cpp): the input checks, the CPU value checks, the compute-dtype copies and the outputs.
// Torch headers, no CUDA: each backend adds only what is its own (device guard, stream, the kernels).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/DeviceType.h>

#include <tuple>

namespace pointfusion {

struct DensifyArgs {
  int64_t B, N, height, width;
  at::ScalarType in_type;       // the dtype of uv and of the results
  at::ScalarType compute_type;  // float64 for float64, float32 otherwise
  at::Tensor uv;                // [B, N, 2] contiguous, compute_type
  at::Tensor depth;             // [B, N] contiguous, compute_type
  at::Tensor lengths;           // [B] contiguous int64, or undefined
  at::Tensor dense, distance;   // [B, 1, H, W] compute_type, uninitialised: the kernels write every element

  const int64_t* lengths_ptr() const;
  // (dense, distance) in the dtype of uv.
  std::tuple<at::Tensor, at::Tensor> result() const;
};

// Checks the inputs (check_densify_inputs, then on the CPU the lengths values), asserts that they are on
// `backend` (the dispatch key that called), and prepares the arguments. Defined in csrc/densify.cpp.
DensifyArgs densify_args(const at::Tensor& uv, const at::Tensor& depth, const c10::optional<at::Tensor>& lengths,
                         int64_t height, int64_t width, int64_t sectors, double power, c10::DeviceType backend);

}  // namespace pointfusion
