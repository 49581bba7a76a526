// CPU kernel of pointfusion::knn and its registration.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <limits>
#include <vector>

#include "pointfusion/checks.h"
#include "pointfusion/knn_common.h"
#include "pointfusion/ops.h"

namespace pointfusion {
namespace {

constexpr int64_t kBlock = 256;  // points whose distances are computed together (a vectorisable loop)

// Parallel over queries. Points are transposed to [B, D, N] so that the distances from one query to a block
// of points are one vectorisable loop per coordinate; the bounded sorted insertion then scans the block with
// a running threshold (the k-th best so far). Invalid points get a NaN first coordinate, hence a NaN
// distance, which never passes the `<` test.
template <typename T>
void knn_cpu_impl(const at::Tensor& queries,         // [B, M, D] contiguous
                  const at::Tensor& points_t,        // [B, D, N] contiguous, invalid points NaN in coordinate 0
                  const int64_t* q_len, const int64_t* p_len, int64_t k,
                  at::Tensor& out_dist,              // [B, M, k]
                  at::Tensor& out_idx) {             // [B, M, k]
  const int64_t B = queries.size(0), M = queries.size(1), D = queries.size(2), N = points_t.size(2);
  const T* q_ptr = queries.data_ptr<T>();
  const T* p_ptr = points_t.data_ptr<T>();
  T* od_ptr = out_dist.data_ptr<T>();
  int64_t* oi_ptr = out_idx.data_ptr<int64_t>();
  const T inf = std::numeric_limits<T>::infinity();
  const int64_t grain = std::max<int64_t>(1, 16384 / std::max<int64_t>(N * D, 1));

  at::parallel_for(0, B * M, grain, [&](int64_t begin, int64_t end) {
    std::vector<T> block(kBlock);
    for (int64_t qi = begin; qi < end; ++qi) {
      const int64_t b = qi / M, m = qi % M;
      T* od = od_ptr + qi * k;
      int64_t* oi = oi_ptr + qi * k;
      std::fill(od, od + k, inf);
      std::fill(oi, oi + k, int64_t(-1));
      const int64_t nq = q_len ? q_len[b] : M;
      const T* q = q_ptr + qi * D;
      bool valid = m < nq;
      for (int64_t d = 0; d < D && valid; ++d) valid = std::isfinite(q[d]);
      if (!valid) continue;
      const int64_t np = p_len ? p_len[b] : N;
      const T* cloud = p_ptr + b * D * N;
      T threshold = inf;
      for (int64_t n0 = 0; n0 < np; n0 += kBlock) {
        const int64_t bn = std::min(kBlock, np - n0);
        T* acc = block.data();
        if (D == 3) {  // the common case in one fused, vectorisable pass
          const T qx = q[0], qy = q[1], qz = q[2];
          const T* px = cloud + n0;
          const T* py = cloud + N + n0;
          const T* pz = cloud + 2 * N + n0;
          for (int64_t j = 0; j < bn; ++j) {
            const T dx = qx - px[j], dy = qy - py[j], dz = qz - pz[j];
            acc[j] = dx * dx + dy * dy + dz * dz;
          }
        } else {
          std::fill(acc, acc + bn, T(0));
          for (int64_t d = 0; d < D; ++d) {
            const T qd = q[d];
            const T* pd = cloud + d * N + n0;
            for (int64_t j = 0; j < bn; ++j) {
              const T diff = qd - pd[j];
              acc[j] += diff * diff;
            }
          }
        }
        for (int64_t j = 0; j < bn; ++j) {
          if (block[j] < threshold) {
            knn_insert(od, oi, k, block[j], n0 + j);
            threshold = od[k - 1];
          }
        }
      }
    }
  });
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> knn_cpu(const at::Tensor& queries, const at::Tensor& points,
                                           const c10::optional<at::Tensor>& queries_lengths,
                                           const c10::optional<at::Tensor>& points_lengths, int64_t k) {
  check_knn_inputs(queries, points, queries_lengths, points_lengths, k);
  TORCH_INTERNAL_ASSERT(queries.device().is_cpu());
  const int64_t B = queries.size(0), M = queries.size(1), N = points.size(1);
  check_lengths_values_cpu(queries_lengths, "knn", "queries_lengths", M, "M");
  check_lengths_values_cpu(points_lengths, "knn", "points_lengths", N, "N");

  // float16/bfloat16 are computed in float32 (docs/conventions.md, mixed precision).
  const at::ScalarType in_type = queries.scalar_type();
  const at::ScalarType compute_type = (in_type == at::kDouble) ? at::kDouble : at::kFloat;
  const at::Tensor q = queries.to(compute_type).contiguous();
  at::Tensor p = points.to(compute_type);
  const at::Tensor valid = at::isfinite(p).all(-1);  // [B, N]
  at::Tensor p_t = p.transpose(1, 2).contiguous();   // [B, D, N]
  if (N > 0) {
    p_t.select(1, 0).masked_fill_(valid.logical_not(), std::numeric_limits<double>::quiet_NaN());
  }

  at::Tensor dist = at::empty({B, M, k}, q.options());
  at::Tensor idx = at::empty({B, M, k}, q.options().dtype(at::kLong));
  if (B * M > 0) {
    const at::Tensor ql = queries_lengths.has_value() ? queries_lengths->contiguous() : at::Tensor();
    const at::Tensor pl = points_lengths.has_value() ? points_lengths->contiguous() : at::Tensor();
    AT_DISPATCH_FLOATING_TYPES(compute_type, "pointfusion::knn_cpu", [&] {
      knn_cpu_impl<scalar_t>(q, p_t, ql.defined() ? ql.data_ptr<int64_t>() : nullptr,
                             pl.defined() ? pl.data_ptr<int64_t>() : nullptr, k, dist, idx);
    });
  }
  return {dist.to(in_type), idx};
}

TORCH_LIBRARY_IMPL(pointfusion, CPU, m) { m.impl("knn", &knn_cpu); }

}  // namespace pointfusion
