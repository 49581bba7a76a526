// Backend-independent part of the fkaconv ops: the input checks and the argument preparation shared by the CPU and
// CUDA glue (fkaconv_args.h). The fake kernels in pointfusion/ops/fkaconv.py mirror the checks message for message,
// in the same order (the idx value check runs in Python for CUDA tensors, when value checks are on).
#include <ATen/ATen.h>

#include "pointfusion/checks.h"
#include "pointfusion/fkaconv_args.h"
#include "pointfusion/fkaconv_common.h"
#include "pointfusion/ops.h"

namespace pointfusion {

namespace {

void check_same(const char* op, const char* name, const at::Tensor& t, const at::Tensor& u) {
  PF_CHECK(t.scalar_type() == u.scalar_type(), op, name, " must have the dtype of u (", u.scalar_type(), "), got ",
           t.scalar_type());
  PF_CHECK(t.device() == u.device(), op, name, " must be on the device of u (", u.device(), "), got ", t.device());
}

// Shape/dtype/device check of a gradient or saved tensor against the expected sizes.
void check_fkaconv_like(const char* op, const char* name, const at::Tensor& t, at::IntArrayRef sizes,
                        const at::Tensor& u) {
  PF_CHECK(t.sizes() == sizes, op, name, " must be ", sizes, ", got ", t.sizes());
  check_same(op, name, t, u);
}

// CPU value check of idx: entries in [-1, N) (N < 0: only the lower bound).
void check_fkaconv_idx_values_cpu(const char* op, const at::Tensor& idx, int64_t N) {
  if (!idx.device().is_cpu() || idx.numel() == 0) return;
  const int64_t lo = idx.min().item<int64_t>();
  const int64_t hi = idx.max().item<int64_t>();
  if (N >= 0) {
    PF_CHECK_VALUE(lo >= -1 && hi < N, op, "idx must lie in [-1, N) = [-1, ", N, "), got values in [", lo, ", ", hi,
                   "]");
  } else {
    PF_CHECK_VALUE(lo >= -1, op, "idx must be >= -1, got values in [", lo, ", ", hi, "]");
  }
}

// Sums the backward kernels' parameter-gradient partials [B, chunks, P] (layout fka_param_layout) in ATen:
// returns the gradients of (fc1 [S, 3], norm1 [B, 3, S], fc2 [S, 2S], norm2 [B, 3, S], fc3 [S, 2S]).
std::vector<at::Tensor> fkaconv_reduce_partials(const at::Tensor& partial, int64_t B, int64_t S) {
  const FkaParamLayout L = fka_param_layout(S);
  const at::Tensor per_sample = partial.sum(1);  // [B, P]
  const at::Tensor all = per_sample.sum(0);      // [P]
  return {all.narrow(0, L.fc1, 3 * S).view({S, 3}).clone(),
          per_sample.narrow(1, L.norm1, 3 * S).reshape({B, 3, S}).clone(),
          all.narrow(0, L.fc2, 2 * S * S).view({S, 2 * S}).clone(),
          per_sample.narrow(1, L.norm2, 3 * S).reshape({B, 3, S}).clone(),
          all.narrow(0, L.fc3, 2 * S * S).view({S, 2 * S}).clone()};
}

// Zeros or uninitialised, as the call's outputs start.
at::Tensor output(const FkaconvArgs& a, at::IntArrayRef sizes) {
  return a.zeroed ? at::zeros(sizes, a.u.options()) : at::empty(sizes, a.u.options());
}
at::Tensor output_like(const FkaconvArgs& a, const at::Tensor& t) {
  return a.zeroed ? at::zeros_like(t, at::MemoryFormat::Contiguous) : at::empty_like(t, at::MemoryFormat::Contiguous);
}

// The checks every fkaconv op starts with: the inputs, the dispatch assertion and the backend's limits; then the
// sizes. x, norm2, fc3: nullptr for the stats ops.
FkaconvArgs checked(const char* op, const at::Tensor* x, const at::Tensor& u, const at::Tensor& w,
                    const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                    const at::Tensor* norm2, const at::Tensor* fc3, c10::DeviceType backend, FkaLimits limits) {
  check_fkaconv_inputs(op, x, u, w, idx, fc1, norm1, fc2, norm2, fc3);
  TORCH_INTERNAL_ASSERT(u.device().type() == backend);
  FkaconvArgs a{};
  a.B = u.size(0);
  a.M = u.size(1);
  a.K = u.size(2);
  a.S = fc1.size(0);
  a.N = x != nullptr ? x->size(1) : 0;
  a.Cin = x != nullptr ? x->size(2) : 0;
  a.backend = backend;
  limits(op, a.B, a.S);
  return a;
}

// After the op's own checks: on the CPU the idx values, then the contiguous inputs and the transposed weights.
void take_inputs(FkaconvArgs& a, const char* op, const at::Tensor* x, const at::Tensor& u, const at::Tensor& w,
                 const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                 const at::Tensor* norm2, const at::Tensor* fc3, bool empty) {
  if (a.backend == c10::DeviceType::CPU) check_fkaconv_idx_values_cpu(op, idx, x != nullptr ? a.N : -1);
  a.empty = empty;
  a.zeroed = empty || a.backend == c10::DeviceType::CPU;  // the CPU kernels skip the rows without a valid entry
  if (x != nullptr) a.x = x->contiguous();
  a.u = u.contiguous();
  a.w = w.contiguous();
  a.idx = idx.contiguous();
  a.fc1 = fc1.contiguous();
  a.fc2 = fc2.contiguous();
  a.fc1t = fc1.t().contiguous();
  a.fc2t = fc2.t().contiguous();
  a.norm1 = norm1.contiguous();
  if (norm2 != nullptr) a.norm2 = norm2->contiguous();
  if (fc3 != nullptr) {
    a.fc3 = fc3->contiguous();
    a.fc3t = fc3->t().contiguous();
  }
}

}  // namespace

void check_fkaconv_inputs(const char* op, const at::Tensor* x, const at::Tensor& u, const at::Tensor& w,
                          const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                          const at::Tensor* norm2, const at::Tensor* fc3) {
  PF_CHECK(u.dim() == 4 && u.size(3) == 3, op, "u must be [B, M, K, 3], got ", u.sizes());
  PF_CHECK(u.scalar_type() == at::kFloat || u.scalar_type() == at::kDouble, op, "u must be float32 or float64, got ",
           u.scalar_type());
  const int64_t B = u.size(0), M = u.size(1), K = u.size(2);
  PF_CHECK(w.sizes() == at::IntArrayRef({B, M, K}), op, "w must be [B, M, K] = [", B, ", ", M, ", ", K, "], got ",
           w.sizes());
  PF_CHECK(idx.sizes() == at::IntArrayRef({B, M, K}), op, "idx must be [B, M, K] = [", B, ", ", M, ", ", K, "], got ",
           idx.sizes());
  PF_CHECK(idx.scalar_type() == at::kLong, op, "idx must be int64, got ", idx.scalar_type());
  PF_CHECK(fc1.dim() == 2 && fc1.size(1) == 3 && fc1.size(0) >= 1, op, "fc1 must be [S, 3] with S >= 1, got ",
           fc1.sizes());
  const int64_t S = fc1.size(0);
  PF_CHECK(norm1.sizes() == at::IntArrayRef({B, 3, S}), op, "norm1 must be [B, 3, S] = [", B, ", 3, ", S, "], got ",
           norm1.sizes());
  PF_CHECK(fc2.sizes() == at::IntArrayRef({S, 2 * S}), op, "fc2 must be [S, 2S] = [", S, ", ", 2 * S, "], got ",
           fc2.sizes());
  if (norm2 != nullptr) {
    PF_CHECK(norm2->sizes() == at::IntArrayRef({B, 3, S}), op, "norm2 must be [B, 3, S] = [", B, ", 3, ", S, "], got ",
             norm2->sizes());
  }
  if (fc3 != nullptr) {
    PF_CHECK(fc3->sizes() == at::IntArrayRef({S, 2 * S}), op, "fc3 must be [S, 2S] = [", S, ", ", 2 * S, "], got ",
             fc3->sizes());
  }
  if (x != nullptr) {
    PF_CHECK(x->dim() == 3 && x->size(0) == B, op, "x must be [B, N, Cin] with B = ", B, ", got ", x->sizes());
    check_same(op, "x", *x, u);
  }
  check_same(op, "w", w, u);
  PF_CHECK(idx.device() == u.device(), op, "idx must be on the device of u (", u.device(), "), got ", idx.device());
  check_same(op, "fc1", fc1, u);
  check_same(op, "norm1", norm1, u);
  check_same(op, "fc2", fc2, u);
  if (norm2 != nullptr) check_same(op, "norm2", *norm2, u);
  if (fc3 != nullptr) check_same(op, "fc3", *fc3, u);
}

FkaconvArgs fkaconv_stats_args(const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1,
                               const at::Tensor& norm1, const at::Tensor& fc2, c10::DeviceType backend,
                               FkaLimits limits) {
  constexpr const char* op = "fkaconv_stats";
  FkaconvArgs a = checked(op, nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr, backend, limits);
  take_inputs(a, op, nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr, a.B * a.M == 0 || a.K == 0);
  a.out_mean = output(a, {a.B, a.M, a.S});
  a.out_m2 = output(a, {a.B, a.M, a.S});
  return a;
}

FkaconvArgs fkaconv_stats_backward_args(const at::Tensor& grad_mean, const at::Tensor& grad_m2, const at::Tensor& mean,
                                        const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                        const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                        c10::DeviceType backend, FkaLimits limits) {
  constexpr const char* op = "_fkaconv_stats_backward";
  FkaconvArgs a = checked(op, nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr, backend, limits);
  check_fkaconv_like(op, "grad_mean", grad_mean, {a.B, a.M, a.S}, u);
  check_fkaconv_like(op, "grad_m2", grad_m2, {a.B, a.M, a.S}, u);
  check_fkaconv_like(op, "mean", mean, {a.B, a.M, a.S}, u);
  take_inputs(a, op, nullptr, u, w, idx, fc1, norm1, fc2, nullptr, nullptr, a.B * a.M == 0 || a.K == 0);
  a.grad_mean = grad_mean.contiguous();
  a.grad_m2 = grad_m2.contiguous();
  a.mean = mean.contiguous();
  a.grad_u = output_like(a, a.u);
  a.grad_w = output_like(a, a.w);
  return a;
}

FkaconvArgs fkaconv_aggregate_args(const at::Tensor& x, const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                   const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                   const at::Tensor& norm2, const at::Tensor& fc3, c10::DeviceType backend,
                                   FkaLimits limits) {
  constexpr const char* op = "fkaconv_aggregate";
  FkaconvArgs a = checked(op, &x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3, backend, limits);
  take_inputs(a, op, &x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3, a.B * a.M * a.Cin == 0 || a.K == 0);
  a.out_F = output(a, {a.B, a.M, a.S, a.Cin});
  return a;
}

FkaconvArgs fkaconv_aggregate_backward_args(const at::Tensor& grad_F, const at::Tensor& x, const at::Tensor& u,
                                            const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1,
                                            const at::Tensor& norm1, const at::Tensor& fc2, const at::Tensor& norm2,
                                            const at::Tensor& fc3, c10::DeviceType backend, FkaLimits limits) {
  constexpr const char* op = "_fkaconv_aggregate_backward";
  FkaconvArgs a = checked(op, &x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3, backend, limits);
  check_fkaconv_like(op, "grad_F", grad_F, {a.B, a.M, a.S, a.Cin}, u);
  take_inputs(a, op, &x, u, w, idx, fc1, norm1, fc2, &norm2, &fc3, a.B * a.M == 0 || a.K == 0);
  a.grad_F = grad_F.contiguous();
  a.grad_x = output_like(a, a.x);
  a.grad_u = output_like(a, a.u);
  a.grad_w = output_like(a, a.w);
  // The alignment weights A of every entry (S values each) for the grad_x pass; never the gathered features.
  if (!a.empty) a.align = at::empty({a.B, a.M, a.K, a.S}, a.u.options());
  return a;
}

at::Tensor FkaconvArgs::partials(int64_t rows) const {
  const int64_t blocks = empty ? 1 : (M + rows - 1) / rows;
  const int64_t P = fka_param_layout(S).size;
  return zeroed ? at::zeros({B, blocks, P}, u.options()) : at::empty({B, blocks, P}, u.options());
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> FkaconvArgs::stats_backward_result(
    const at::Tensor& partial) const {
  const std::vector<at::Tensor> g = fkaconv_reduce_partials(partial, B, S);
  return {grad_u, grad_w, g[0], g[1], g[2]};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
FkaconvArgs::aggregate_backward_result(const at::Tensor& partial) const {
  const std::vector<at::Tensor> g = fkaconv_reduce_partials(partial, B, S);
  return {grad_x, grad_u, grad_w, g[0], g[1], g[2], g[3], g[4]};
}

}  // namespace pointfusion
