// CUDA glue of the fkaconv ops: after the preparation both backends share (fkaconv_args.h), the device guard, the
// stream, the launch geometry, the inverse neighbour index for grad_x (a stable sort: deterministic) and dtype
// dispatch. The kernels are in fkaconv_kernel.cu and see no torch headers (docs/build.md, rule 1).
#include <ATen/ATen.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "pointfusion/checks.h"
#include "pointfusion/fkaconv_args.h"
#include "pointfusion/fkaconv_common.h"
#include "pointfusion/fkaconv_launch.h"
#include "pointfusion/ops.h"

namespace pointfusion {
namespace {

// The CUDA kernels' limits (FkaLimits of fkaconv_args.h): S = kFkaS, B within the grid's y dimension.
void check_cuda_limits(const char* op, int64_t B, int64_t S) {
  PF_CHECK(S == cuda::kFkaS, op, "the CUDA kernels support S = ", cuda::kFkaS, " kernel elements, got S = ", S);
  PF_CHECK(B <= 65535, op, "the CUDA kernels support B <= 65535, got B = ", B);
}

int64_t max_smem_bytes() { return int64_t(at::cuda::getCurrentDeviceProperties()->sharedMemPerBlockOptin); }

int64_t rows_per_block(const char* op, const FkaconvArgs& a, bool backward, bool aggregate) {
  int64_t rows = 0;
  AT_DISPATCH_FLOATING_TYPES(a.u.scalar_type(), "pointfusion::fkaconv_rows_per_block", [&] {
    rows = cuda::fkaconv_rows_per_block<scalar_t>(a.K, backward, aggregate, max_smem_bytes());
  });
  PF_CHECK(rows > 0, op, "K = ", a.K, " neighbours do not fit the shared memory of the CUDA kernels (",
           max_smem_bytes(), " bytes per block)");
  return rows;
}

// Inverse neighbour index of the aggregate backward's grad_x pass: the entries sorted by the point they read
// (b * N + idx; missing or out-of-range entries last), stable, so each point sums its entries in increasing flat
// index. Returns (order [B*M*K], offsets [B*N + 1]), both int64.
std::tuple<at::Tensor, at::Tensor> inverse_index(const FkaconvArgs& a) {
  const int64_t B = a.B, N = a.N;
  const at::Tensor flat = a.idx.reshape({B, a.M * a.K});
  const at::Tensor base = at::arange(B, a.idx.options()).mul_(N).unsqueeze(1);
  const at::Tensor keys =
      at::where(flat.ge(0).logical_and_(flat.lt(N)), flat + base, at::full({}, B * N, a.idx.options())).reshape(-1);
  const auto sorted = at::sort(keys, /*stable=*/true, /*dim=*/0, /*descending=*/false);
  return {std::get<1>(sorted).contiguous(),
          at::searchsorted(std::get<0>(sorted), at::arange(B * N + 1, a.idx.options())).contiguous()};
}

// The forward kernel of a non-empty call: stats, or (kAggregate) aggregate.
template <bool kAggregate>
void launch_forward(const FkaconvArgs& a) {
  constexpr const char* op = kAggregate ? "fkaconv_aggregate" : "fkaconv_stats";
  constexpr const char* name = kAggregate ? "pointfusion::fkaconv_aggregate_cuda" : "pointfusion::fkaconv_stats_cuda";
  const int64_t rows = rows_per_block(op, a, false, kAggregate);
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(a.u.scalar_type(), name, [&] {
    const FkaKernelArgs<scalar_t> k = fkaconv_kernel_args<scalar_t>(a);
    check_launch(cuda::fkaconv_forward_launch<scalar_t>(k, kAggregate, rows, max_smem_bytes(), stream), op);
  });
}

// The backward kernels of a call (none when it is empty), with the aggregate backward's grad_x pass; returns the
// parameter-gradient partials.
template <bool kAggregate>
at::Tensor launch_backward(const FkaconvArgs& a) {
  constexpr const char* op = kAggregate ? "_fkaconv_aggregate_backward" : "_fkaconv_stats_backward";
  constexpr const char* name =
      kAggregate ? "pointfusion::fkaconv_aggregate_backward_cuda" : "pointfusion::fkaconv_stats_backward_cuda";
  if (a.empty) return a.partials(1);
  const int64_t rows = rows_per_block(op, a, true, kAggregate);
  const at::Tensor partial = a.partials(rows);
  at::Tensor order, offsets;
  if constexpr (kAggregate) std::tie(order, offsets) = inverse_index(a);
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(a.u.scalar_type(), name, [&] {
    const FkaKernelArgs<scalar_t> k = fkaconv_kernel_args<scalar_t>(a, partial);
    check_launch(cuda::fkaconv_backward_launch<scalar_t>(k, kAggregate, rows, max_smem_bytes(), stream), op);
    if constexpr (kAggregate) {
      check_launch(cuda::fkaconv_grad_x_launch<scalar_t>(k.align, k.grad_F, order.data_ptr<int64_t>(),
                                                         offsets.data_ptr<int64_t>(), a.B * a.N, a.K, a.Cin,
                                                         a.grad_x.data_ptr<scalar_t>(), stream),
                   op);
    }
  });
  return partial;
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> fkaconv_stats_cuda(const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                                      const at::Tensor& fc1, const at::Tensor& norm1,
                                                      const at::Tensor& fc2) {
  const FkaconvArgs a = fkaconv_stats_args(u, w, idx, fc1, norm1, fc2, c10::DeviceType::CUDA, check_cuda_limits);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  if (!a.empty) launch_forward<false>(a);
  return {a.out_mean, a.out_m2};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> fkaconv_stats_backward_cuda(
    const at::Tensor& grad_mean, const at::Tensor& grad_m2, const at::Tensor& mean, const at::Tensor& u,
    const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2) {
  const FkaconvArgs a = fkaconv_stats_backward_args(grad_mean, grad_m2, mean, u, w, idx, fc1, norm1, fc2,
                                                    c10::DeviceType::CUDA, check_cuda_limits);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  return a.stats_backward_result(launch_backward<false>(a));
}

at::Tensor fkaconv_aggregate_cuda(const at::Tensor& x, const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                  const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                  const at::Tensor& norm2, const at::Tensor& fc3) {
  const FkaconvArgs a =
      fkaconv_aggregate_args(x, u, w, idx, fc1, norm1, fc2, norm2, fc3, c10::DeviceType::CUDA, check_cuda_limits);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  if (!a.empty) launch_forward<true>(a);
  return a.out_F;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
fkaconv_aggregate_backward_cuda(const at::Tensor& grad_F, const at::Tensor& x, const at::Tensor& u, const at::Tensor& w,
                                const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1,
                                const at::Tensor& fc2, const at::Tensor& norm2, const at::Tensor& fc3) {
  const FkaconvArgs a = fkaconv_aggregate_backward_args(grad_F, x, u, w, idx, fc1, norm1, fc2, norm2, fc3,
                                                        c10::DeviceType::CUDA, check_cuda_limits);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  return a.aggregate_backward_result(launch_backward<true>(a));
}

TORCH_LIBRARY_IMPL(pointfusion, CUDA, m) {
  m.impl("fkaconv_stats", &fkaconv_stats_cuda);
  m.impl("_fkaconv_stats_backward", &fkaconv_stats_backward_cuda);
  m.impl("fkaconv_aggregate", &fkaconv_aggregate_cuda);
  m.impl("_fkaconv_aggregate_backward", &fkaconv_aggregate_backward_cuda);
}

}  // namespace pointfusion
