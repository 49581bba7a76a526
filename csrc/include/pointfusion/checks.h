// The C++ check helpers of every op (host side): input checks whose messages name the op, the argument and the
// value received (docs/conventions.md, validation and error messages), and check_launch for the CUDA glue. The
// fake kernels and Python wrappers raise the same messages through pointfusion/ops/_common.py.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#ifdef PF_WITH_CUDA
#include <cuda_runtime_api.h>
#endif

#include <string>

namespace pointfusion {

// "pointfusion::knn: queries must be [B, M, D], got [2, 3]"
#define PF_CHECK(cond, op, ...) TORCH_CHECK(cond, "pointfusion::", op, ": ", __VA_ARGS__)
#define PF_CHECK_VALUE(cond, op, ...) TORCH_CHECK_VALUE(cond, "pointfusion::", op, ": ", __VA_ARGS__)

// An optional lengths tensor: int64 [B] on `device`.
inline void check_lengths(const c10::optional<at::Tensor>& lengths, const char* op, const char* name, int64_t B,
                          const at::Device& device) {
  if (!lengths.has_value()) return;
  const at::Tensor& l = *lengths;
  PF_CHECK(l.scalar_type() == at::kLong, op, name, " must be int64, got ", l.scalar_type());
  PF_CHECK(l.dim() == 1 && l.size(0) == B, op, name, " must be [B] = [", B, "], got ", l.sizes());
  PF_CHECK(l.device() == device, op, name, " must be on ", device, " like the other inputs, got ", l.device());
}

// Values of a CPU lengths tensor must lie in [0, size]; CUDA values are checked in Python when validation is on
// (a device sync) and clamped by the kernels otherwise (docs/conventions.md, validation and error messages).
inline void check_lengths_values_cpu(const c10::optional<at::Tensor>& lengths, const char* op, const char* name,
                                     int64_t size, const char* size_name) {
  if (!lengths.has_value() || !lengths->device().is_cpu() || lengths->numel() == 0) return;
  const int64_t lo = lengths->min().item<int64_t>();
  const int64_t hi = lengths->max().item<int64_t>();
  PF_CHECK_VALUE(lo >= 0 && hi <= size, op, name, " must lie in [0, ", size_name, "] = [0, ", size,
                 "], got values in [", lo, ", ", hi, "]");
}

#ifdef PF_WITH_CUDA
// The status of a kernel launch (what a *_launch function of csrc/include/pointfusion/*_launch.h returns):
// "pointfusion::knn: CUDA kernel launch failed: invalid argument".
inline void check_launch(cudaError_t err, const char* op) {
  PF_CHECK(err == cudaSuccess, op, "CUDA kernel launch failed: ", cudaGetErrorString(err));
}
#endif

}  // namespace pointfusion
