// Host-side preparation of the fkaconv ops (pointfusion::fkaconv_stats, pointfusion::fkaconv_aggregate and their
// backward ops) shared by their CPU glue (csrc/cpu/fkaconv_cpu.cpp) and CUDA glue (csrc/cuda/fkaconv_cuda.cpp):
// per op an entry with every check (check_fkaconv_inputs of ops.h, the dispatch assertion that the inputs are on
// `backend`, the backend's kernel limits, the saved and gradient tensors, on the CPU the idx values), the contiguous
// inputs, the transposed weight copies and the outputs. Torch headers, no CUDA: each backend adds only what is its
// own (device guard, stream, the partials' granularity, the kernels). Defined in csrc/fkaconv.cpp.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/DeviceType.h>

#include <tuple>

#include "pointfusion/fkaconv_common.h"

namespace pointfusion {

// The kernel limits of one backend, checked after the input checks: op, B, S (PF_CHECK on failure).
using FkaLimits = void (*)(const char* op, int64_t B, int64_t S);

// The arguments of one fkaconv call; tensors an op does not have are undefined.
struct FkaconvArgs {
  int64_t B, M, K, S, N, Cin;  // N = Cin = 0 for the stats ops
  bool empty;                  // nothing for the kernels to do (no row with an entry, or no channel): outputs are 0
  bool zeroed;                 // outputs and partials start at 0 (the CPU, and empty calls), else uninitialised
  c10::DeviceType backend;
  // Inputs, contiguous: x [B, N, Cin] (aggregate ops), u, w, idx, fc1, fc2, fc3 (aggregate ops), their
  // transposes fc1t [3, S], fc2t, fc3t [2S, S], norm1, norm2 (aggregate ops); grad_mean, grad_m2, mean (stats
  // backward), grad_F (aggregate backward).
  at::Tensor x, u, w, idx, fc1, fc2, fc3, fc1t, fc2t, fc3t, norm1, norm2, grad_mean, grad_m2, mean, grad_F;
  // Outputs: out_mean, out_m2 [B, M, S] (stats), out_F [B, M, S, Cin] (aggregate), grad_x, grad_u, grad_w (the
  // shapes of x, u, w; backward ops), and align [B, M, K, S], the aggregate backward's alignment weights of every
  // entry for the grad_x pass (uninitialised scratch; undefined for an empty call).
  at::Tensor out_mean, out_m2, out_F, grad_x, grad_u, grad_w, align;

  // The parameter-gradient partials of the backward kernels, one row per `rows` rows of a sample (at least one
  // row): [B, ceil(M / rows), P], P = fka_param_layout(S).size; zeros when `zeroed`.
  at::Tensor partials(int64_t rows) const;
  // The backward ops' results, the parameter gradients summed from `partial` (fkaconv_reduce_partials).
  std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> stats_backward_result(
      const at::Tensor& partial) const;
  std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
  aggregate_backward_result(const at::Tensor& partial) const;
};

// The kernels' view of a call (both backends): every tensor of `a` (nullptr where undefined) and the backward's
// `partial`.
template <typename T>
FkaKernelArgs<T> fkaconv_kernel_args(const FkaconvArgs& a, const at::Tensor& partial = at::Tensor()) {
  auto in = [](const at::Tensor& t) -> const T* { return t.defined() ? t.data_ptr<T>() : nullptr; };
  auto out = [](const at::Tensor& t) -> T* { return t.defined() ? t.data_ptr<T>() : nullptr; };
  FkaKernelArgs<T> k;
  k.x = in(a.x);
  k.u = in(a.u);
  k.w = in(a.w);
  k.idx = a.idx.data_ptr<int64_t>();
  k.fc1 = in(a.fc1);
  k.fc2 = in(a.fc2);
  k.fc3 = in(a.fc3);
  k.fc1t = in(a.fc1t);
  k.fc2t = in(a.fc2t);
  k.fc3t = in(a.fc3t);
  k.norm1 = in(a.norm1);
  k.norm2 = in(a.norm2);
  k.grad_F = in(a.grad_F);
  k.grad_mean = in(a.grad_mean);
  k.grad_m2 = in(a.grad_m2);
  k.mean = in(a.mean);
  k.out_F = out(a.out_F);
  k.out_mean = out(a.out_mean);
  k.out_m2 = out(a.out_m2);
  k.grad_u = out(a.grad_u);
  k.grad_w = out(a.grad_w);
  k.partial = out(partial);
  k.align = out(a.align);
  k.B = a.B;
  k.M = a.M;
  k.K = a.K;
  k.N = a.N;
  k.Cin = a.Cin;
  return k;
}

FkaconvArgs fkaconv_stats_args(const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1,
                               const at::Tensor& norm1, const at::Tensor& fc2, c10::DeviceType backend,
                               FkaLimits limits);
FkaconvArgs fkaconv_stats_backward_args(const at::Tensor& grad_mean, const at::Tensor& grad_m2, const at::Tensor& mean,
                                        const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                        const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                        c10::DeviceType backend, FkaLimits limits);
FkaconvArgs fkaconv_aggregate_args(const at::Tensor& x, const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                   const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                   const at::Tensor& norm2, const at::Tensor& fc3, c10::DeviceType backend,
                                   FkaLimits limits);
FkaconvArgs fkaconv_aggregate_backward_args(const at::Tensor& grad_F, const at::Tensor& x, const at::Tensor& u,
                                            const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1,
                                            const at::Tensor& norm1, const at::Tensor& fc2, const at::Tensor& norm2,
                                            const at::Tensor& fc3, c10::DeviceType backend, FkaLimits limits);

}  // namespace pointfusion
