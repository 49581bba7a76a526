// Backend-independent part of the fkaconv ops: the input checks shared by the CPU and CUDA kernels. The fake
// kernels in pointfusion/ops/fkaconv.py mirror them message for message, in the same order.
#include <ATen/ATen.h>

#include "pointfusion/checks.h"
#include "pointfusion/fkaconv_common.h"
#include "pointfusion/ops.h"

namespace pointfusion {

namespace {

void check_same(const char* op, const char* name, const at::Tensor& t, const at::Tensor& u) {
  PF_CHECK(t.scalar_type() == u.scalar_type(), op, name, " must have the dtype of u (", u.scalar_type(), "), got ",
           t.scalar_type());
  PF_CHECK(t.device() == u.device(), op, name, " must be on the device of u (", u.device(), "), got ", t.device());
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

void check_fkaconv_like(const char* op, const char* name, const at::Tensor& t, at::IntArrayRef sizes,
                        const at::Tensor& u) {
  PF_CHECK(t.sizes() == sizes, op, name, " must be ", sizes, ", got ", t.sizes());
  check_same(op, name, t, u);
}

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

}  // namespace pointfusion
