// CUDA glue of pointfusion::knn: checks, device guard, stream, allocation, dtype dispatch; the kernels are in
// knn_kernel.cu and see no torch headers (docs/build.md, rule 1).
#include <ATen/ATen.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "pointfusion/checks.h"
#include "pointfusion/knn_launch.h"
#include "pointfusion/ops.h"

namespace pointfusion {

std::tuple<at::Tensor, at::Tensor> knn_cuda(const at::Tensor& queries, const at::Tensor& points,
                                            const c10::optional<at::Tensor>& queries_lengths,
                                            const c10::optional<at::Tensor>& points_lengths, int64_t k) {
  check_knn_inputs(queries, points, queries_lengths, points_lengths, k);
  TORCH_INTERNAL_ASSERT(queries.device().is_cuda());
  const c10::cuda::OptionalCUDAGuard guard(queries.device());
  const int64_t B = queries.size(0), M = queries.size(1), N = points.size(1), D = queries.size(2);

  const at::ScalarType in_type = queries.scalar_type();
  const at::ScalarType compute_type = (in_type == at::kDouble) ? at::kDouble : at::kFloat;
  const at::Tensor q = queries.to(compute_type).contiguous();
  const at::Tensor p = points.to(compute_type).contiguous();
  at::Tensor dist = at::empty({B, M, k}, q.options());
  at::Tensor idx = at::empty({B, M, k}, q.options().dtype(at::kLong));
  if (B * M == 0) return {dist.to(in_type), idx};

  const at::Tensor ql = queries_lengths.has_value() ? queries_lengths->contiguous() : at::Tensor();
  const at::Tensor pl = points_lengths.has_value() ? points_lengths->contiguous() : at::Tensor();
  const int num_sms = at::cuda::getCurrentDeviceProperties()->multiProcessorCount;
  const int64_t chunks = cuda::knn_num_chunks(B, M, N, k, num_sms);
  at::Tensor scratch_dist, scratch_idx;
  if (chunks > 1) {
    scratch_dist = at::empty({chunks, B, M, k}, q.options());
    scratch_idx = at::empty({chunks, B, M, k}, q.options().dtype(at::kInt));
  }
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(compute_type, "pointfusion::knn_cuda", [&] {
    check_launch(cuda::knn_launch<scalar_t>(
                     q.data_ptr<scalar_t>(), p.data_ptr<scalar_t>(), ql.defined() ? ql.data_ptr<int64_t>() : nullptr,
                     pl.defined() ? pl.data_ptr<int64_t>() : nullptr, B, M, N, D, k, chunks, dist.data_ptr<scalar_t>(),
                     idx.data_ptr<int64_t>(), chunks > 1 ? scratch_dist.data_ptr<scalar_t>() : nullptr,
                     chunks > 1 ? scratch_idx.data_ptr<int32_t>() : nullptr, stream),
                 "knn");
  });
  return {dist.to(in_type), idx};
}

TORCH_LIBRARY_IMPL(pointfusion, CUDA, m) { m.impl("knn", &knn_cuda); }

}  // namespace pointfusion
