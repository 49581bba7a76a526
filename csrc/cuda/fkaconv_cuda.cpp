// CUDA glue of the fkaconv ops: checks, device guard, stream, allocation, the transposed weight copies, the
// inverse neighbour index for grad_x (a stable sort: deterministic), dtype dispatch and the partial reduction.
// The kernels are in fkaconv_kernel.cu and see no torch headers (docs/build.md, rule 1).
#include <ATen/ATen.h>
#include <ATen/cuda/CUDAContext.h>
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "pointfusion/checks.h"
#include "pointfusion/fkaconv_common.h"
#include "pointfusion/fkaconv_launch.h"
#include "pointfusion/ops.h"

namespace pointfusion {
namespace {

void check_cuda_sizes(const char* op, const at::Tensor& u, const at::Tensor& fc1) {
  TORCH_INTERNAL_ASSERT(u.device().is_cuda());
  PF_CHECK(fc1.size(0) == cuda::kFkaS, op, "the CUDA kernels support S = ", cuda::kFkaS,
           " kernel elements, got S = ", fc1.size(0));
  PF_CHECK(u.size(0) <= 65535, op, "the CUDA kernels support B <= 65535, got B = ", u.size(0));
}

int64_t max_smem_bytes() { return int64_t(at::cuda::getCurrentDeviceProperties()->sharedMemPerBlockOptin); }

int64_t rows_per_block(const char* op, const at::Tensor& u, bool backward, bool aggregate) {
  const int64_t K = u.size(2);
  int64_t rows = 0;
  AT_DISPATCH_FLOATING_TYPES(u.scalar_type(), "pointfusion::fkaconv_rows_per_block", [&] {
    rows = cuda::fkaconv_rows_per_block<scalar_t>(K, backward, aggregate, max_smem_bytes());
  });
  PF_CHECK(rows > 0, op, "K = ", K, " neighbours do not fit the shared memory of the CUDA kernels (", max_smem_bytes(),
           " bytes per block)");
  return rows;
}

// Contiguous inputs and the transposed weight copies the kernels read; `args` points into them.
struct Inputs {
  at::Tensor x, u, w, idx, fc1, fc2, fc3, fc1t, fc2t, fc3t, norm1, norm2;
  Inputs(const at::Tensor* x_, const at::Tensor& u_, const at::Tensor& w_, const at::Tensor& idx_,
         const at::Tensor& fc1_, const at::Tensor& norm1_, const at::Tensor& fc2_, const at::Tensor* norm2_,
         const at::Tensor* fc3_)
      : u(u_.contiguous()), w(w_.contiguous()), idx(idx_.contiguous()), fc1(fc1_.contiguous()), fc2(fc2_.contiguous()),
        fc1t(fc1_.t().contiguous()), fc2t(fc2_.t().contiguous()), norm1(norm1_.contiguous()) {
    if (x_ != nullptr) x = x_->contiguous();
    if (norm2_ != nullptr) norm2 = norm2_->contiguous();
    if (fc3_ != nullptr) {
      fc3 = fc3_->contiguous();
      fc3t = fc3_->t().contiguous();
    }
  }

  template <typename T>
  cuda::FkaArgs<T> args() const {
    auto ptr = [](const at::Tensor& t) { return t.defined() ? t.data_ptr<T>() : nullptr; };
    cuda::FkaArgs<T> a;
    a.x = ptr(x);
    a.u = ptr(u);
    a.w = ptr(w);
    a.idx = idx.data_ptr<int64_t>();
    a.fc1 = ptr(fc1);
    a.fc2 = ptr(fc2);
    a.fc3 = ptr(fc3);
    a.fc1t = ptr(fc1t);
    a.fc2t = ptr(fc2t);
    a.fc3t = ptr(fc3t);
    a.norm1 = ptr(norm1);
    a.norm2 = ptr(norm2);
    a.B = u.size(0);
    a.M = u.size(1);
    a.K = u.size(2);
    a.N = x.defined() ? x.size(1) : 0;
    a.Cin = x.defined() ? x.size(2) : 0;
    return a;
  }
};

}  // namespace

std::tuple<at::Tensor, at::Tensor> fkaconv_stats_cuda(const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                                      const at::Tensor& fc1, const at::Tensor& norm1,
                                                      const at::Tensor& fc2) {
  constexpr const char* op = "fkaconv_stats";
  check_fkaconv_inputs(op, nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr);
  check_cuda_sizes(op, u, fc1);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  const int64_t B = u.size(0), M = u.size(1), K = u.size(2), S = fc1.size(0);
  if (B * M == 0 || K == 0) return {at::zeros({B, M, S}, u.options()), at::zeros({B, M, S}, u.options())};
  at::Tensor mean = at::empty({B, M, S}, u.options());
  at::Tensor m2 = at::empty({B, M, S}, u.options());
  const Inputs in(nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr);
  const int64_t rows = rows_per_block(op, u, false, false);
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(u.scalar_type(), "pointfusion::fkaconv_stats_cuda", [&] {
    cuda::FkaArgs<scalar_t> a = in.args<scalar_t>();
    a.out_mean = mean.data_ptr<scalar_t>();
    a.out_m2 = m2.data_ptr<scalar_t>();
    check_launch(cuda::fkaconv_forward_launch<scalar_t>(a, false, rows, max_smem_bytes(), stream), op);
  });
  return {mean, m2};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> fkaconv_stats_backward_cuda(
    const at::Tensor& grad_mean, const at::Tensor& grad_m2, const at::Tensor& mean, const at::Tensor& u,
    const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2) {
  constexpr const char* op = "_fkaconv_stats_backward";
  check_fkaconv_inputs(op, nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr);
  check_cuda_sizes(op, u, fc1);
  const int64_t B = u.size(0), M = u.size(1), K = u.size(2), S = fc1.size(0);
  check_fkaconv_like(op, "grad_mean", grad_mean, {B, M, S}, u);
  check_fkaconv_like(op, "grad_m2", grad_m2, {B, M, S}, u);
  check_fkaconv_like(op, "mean", mean, {B, M, S}, u);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  const FkaParamLayout L = fka_param_layout(S);
  if (B * M == 0 || K == 0) {
    const std::vector<at::Tensor> g = fkaconv_reduce_partials(at::zeros({B, 1, L.size}, u.options()), B, S);
    return {at::zeros_like(u, at::MemoryFormat::Contiguous), at::zeros_like(w, at::MemoryFormat::Contiguous), g[0],
            g[1], g[2]};
  }
  const Inputs in(nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr);
  const at::Tensor gm = grad_mean.contiguous(), gs = grad_m2.contiguous(), mu = mean.contiguous();
  const int64_t rows = rows_per_block(op, u, true, false);
  at::Tensor grad_u = at::empty_like(in.u);
  at::Tensor grad_w = at::empty_like(in.w);
  at::Tensor partial = at::empty({B, (M + rows - 1) / rows, L.size}, u.options());
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(u.scalar_type(), "pointfusion::fkaconv_stats_backward_cuda", [&] {
    cuda::FkaArgs<scalar_t> a = in.args<scalar_t>();
    a.grad_mean = gm.data_ptr<scalar_t>();
    a.grad_m2 = gs.data_ptr<scalar_t>();
    a.mean = mu.data_ptr<scalar_t>();
    a.grad_u = grad_u.data_ptr<scalar_t>();
    a.grad_w = grad_w.data_ptr<scalar_t>();
    a.partial = partial.data_ptr<scalar_t>();
    check_launch(cuda::fkaconv_backward_launch<scalar_t>(a, false, rows, max_smem_bytes(), stream), op);
  });
  const std::vector<at::Tensor> g = fkaconv_reduce_partials(partial, B, S);
  return {grad_u, grad_w, g[0], g[1], g[2]};
}

at::Tensor fkaconv_aggregate_cuda(const at::Tensor& x, const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                  const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                  const at::Tensor& norm2, const at::Tensor& fc3) {
  constexpr const char* op = "fkaconv_aggregate";
  check_fkaconv_inputs(op, &x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3);
  check_cuda_sizes(op, u, fc1);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  const int64_t B = u.size(0), M = u.size(1), K = u.size(2), S = fc1.size(0), Cin = x.size(2);
  if (B * M * Cin == 0 || K == 0) return at::zeros({B, M, S, Cin}, u.options());
  at::Tensor out = at::empty({B, M, S, Cin}, u.options());
  const Inputs in(&x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3);
  const int64_t rows = rows_per_block(op, u, false, true);
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(u.scalar_type(), "pointfusion::fkaconv_aggregate_cuda", [&] {
    cuda::FkaArgs<scalar_t> a = in.args<scalar_t>();
    a.out_F = out.data_ptr<scalar_t>();
    check_launch(cuda::fkaconv_forward_launch<scalar_t>(a, true, rows, max_smem_bytes(), stream), op);
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
fkaconv_aggregate_backward_cuda(const at::Tensor& grad_F, const at::Tensor& x, const at::Tensor& u, const at::Tensor& w,
                                const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1,
                                const at::Tensor& fc2, const at::Tensor& norm2, const at::Tensor& fc3) {
  constexpr const char* op = "_fkaconv_aggregate_backward";
  check_fkaconv_inputs(op, &x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3);
  check_cuda_sizes(op, u, fc1);
  const int64_t B = u.size(0), M = u.size(1), K = u.size(2), S = fc1.size(0);
  const int64_t N = x.size(1), Cin = x.size(2);
  check_fkaconv_like(op, "grad_F", grad_F, {B, M, S, Cin}, u);
  const c10::cuda::OptionalCUDAGuard guard(u.device());
  const FkaParamLayout L = fka_param_layout(S);
  if (B * M == 0 || K == 0) {
    const std::vector<at::Tensor> g = fkaconv_reduce_partials(at::zeros({B, 1, L.size}, u.options()), B, S);
    return {at::zeros_like(x, at::MemoryFormat::Contiguous),
            at::zeros_like(u, at::MemoryFormat::Contiguous),
            at::zeros_like(w, at::MemoryFormat::Contiguous),
            g[0],
            g[1],
            g[2],
            g[3],
            g[4]};
  }
  const Inputs in(&x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3);
  const at::Tensor gF = grad_F.contiguous();
  const int64_t rows = rows_per_block(op, u, true, true);
  at::Tensor grad_x = at::empty_like(in.x);
  at::Tensor grad_u = at::empty_like(in.u);
  at::Tensor grad_w = at::empty_like(in.w);
  at::Tensor partial = at::empty({B, (M + rows - 1) / rows, L.size}, u.options());
  // The alignment weights A of every entry (S values each), for grad_x; never the gathered features.
  at::Tensor align = at::empty({B, M, K, S}, u.options());
  // Inverse neighbour index: the entries sorted by the point they read (b * N + idx; missing or out-of-range
  // entries last), stable, so each point sums its entries in increasing flat index.
  const at::Tensor flat = in.idx.reshape({B, M * K});
  const at::Tensor base = at::arange(B, in.idx.options()).mul_(N).unsqueeze(1);
  const at::Tensor keys =
      at::where(flat.ge(0).logical_and_(flat.lt(N)), flat + base, at::full({}, B * N, in.idx.options())).reshape(-1);
  const auto sorted = at::sort(keys, /*stable=*/true, /*dim=*/0, /*descending=*/false);
  const at::Tensor order = std::get<1>(sorted).contiguous();
  const at::Tensor offsets =
      at::searchsorted(std::get<0>(sorted), at::arange(B * N + 1, in.idx.options())).contiguous();
  const cudaStream_t stream = at::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES(u.scalar_type(), "pointfusion::fkaconv_aggregate_backward_cuda", [&] {
    cuda::FkaArgs<scalar_t> a = in.args<scalar_t>();
    a.grad_F = gF.data_ptr<scalar_t>();
    a.grad_u = grad_u.data_ptr<scalar_t>();
    a.grad_w = grad_w.data_ptr<scalar_t>();
    a.partial = partial.data_ptr<scalar_t>();
    a.align = align.data_ptr<scalar_t>();
    check_launch(cuda::fkaconv_backward_launch<scalar_t>(a, true, rows, max_smem_bytes(), stream), op);
    check_launch(cuda::fkaconv_grad_x_launch<scalar_t>(align.data_ptr<scalar_t>(), gF.data_ptr<scalar_t>(),
                                                       order.data_ptr<int64_t>(), offsets.data_ptr<int64_t>(), B * N, K,
                                                       Cin, grad_x.data_ptr<scalar_t>(), stream),
                 op);
  });
  const std::vector<at::Tensor> g = fkaconv_reduce_partials(partial, B, S);
  return {grad_x, grad_u, grad_w, g[0], g[1], g[2], g[3], g[4]};
}

TORCH_LIBRARY_IMPL(pointfusion, CUDA, m) {
  m.impl("fkaconv_stats", &fkaconv_stats_cuda);
  m.impl("_fkaconv_stats_backward", &fkaconv_stats_backward_cuda);
  m.impl("fkaconv_aggregate", &fkaconv_aggregate_cuda);
  m.impl("_fkaconv_aggregate_backward", &fkaconv_aggregate_backward_cuda);
}

}  // namespace pointfusion
