// Declarations of pointfusion's backend functions. The schemas (the public contract, what torch.ops sees) are in
// csrc/pointfusion.cpp; the Python wrappers with defaults and docs are in pointfusion/ops/.
#pragma once

#include <ATen/core/Tensor.h>

#include <tuple>

namespace pointfusion {

// ---- knn -------------------------------------------------------------------------------------------------------
// Exact k nearest neighbours of each query among the points of the same cloud.
// Args:
//   queries          [B, M, D] float16/bfloat16/float32/float64
//   points           [B, N, D] same dtype and device
//   queries_lengths  optional int64 [B]: valid queries per cloud (default M); rows past it get -1 / +inf
//   points_lengths   optional int64 [B]: valid points per cloud (default N)
//   k                > 0; may exceed the number of valid points (the rest is -1 / +inf)
// Returns (dist, idx):
//   dist  [B, M, k] dtype of the inputs: squared Euclidean distances, ascending, +inf where idx == -1
//   idx   [B, M, k] int64: indices into the cloud's N points, ties broken by the lower index, -1 = none
// Points and queries with a non-finite coordinate are invalid: never neighbours; invalid queries get -1 / +inf.
// float16/bfloat16 inputs are computed in float32 and the distances rounded to the input dtype at the end.
void check_knn_inputs(const at::Tensor& queries, const at::Tensor& points,
                      const c10::optional<at::Tensor>& queries_lengths,
                      const c10::optional<at::Tensor>& points_lengths, int64_t k);

std::tuple<at::Tensor, at::Tensor> knn_cpu(const at::Tensor& queries, const at::Tensor& points,
                                           const c10::optional<at::Tensor>& queries_lengths,
                                           const c10::optional<at::Tensor>& points_lengths, int64_t k);

#ifdef PF_WITH_CUDA
std::tuple<at::Tensor, at::Tensor> knn_cuda(const at::Tensor& queries, const at::Tensor& points,
                                            const c10::optional<at::Tensor>& queries_lengths,
                                            const c10::optional<at::Tensor>& points_lengths, int64_t k);
#endif

}  // namespace pointfusion
