// Backend-independent part of pointfusion::knn: the input checks shared by the CPU and CUDA kernels. The fake
// kernel in pointfusion/ops/knn.py mirrors them message for message.
#include "pointfusion/checks.h"
#include "pointfusion/ops.h"

namespace pointfusion {

void check_knn_inputs(const at::Tensor& queries, const at::Tensor& points,
                      const c10::optional<at::Tensor>& queries_lengths, const c10::optional<at::Tensor>& points_lengths,
                      int64_t k) {
  constexpr const char* op = "knn";
  PF_CHECK(queries.dim() == 3, op, "queries must be [B, M, D], got ", queries.sizes());
  PF_CHECK(points.dim() == 3, op, "points must be [B, N, D], got ", points.sizes());
  PF_CHECK(queries.size(0) == points.size(0), op, "queries and points must have the same batch size B, got ",
           queries.size(0), " and ", points.size(0));
  PF_CHECK(queries.size(2) == points.size(2), op, "queries and points must have the same point dimension D, got ",
           queries.size(2), " and ", points.size(2));
  PF_CHECK(queries.size(2) >= 1, op, "point dimension D must be >= 1, got ", queries.size(2));
  PF_CHECK(at::isFloatingType(queries.scalar_type()), op, "queries must be a floating-point tensor, got ",
           queries.scalar_type());
  PF_CHECK(queries.scalar_type() == points.scalar_type(), op, "queries and points must have the same dtype, got ",
           queries.scalar_type(), " and ", points.scalar_type());
  PF_CHECK(queries.device() == points.device(), op, "queries and points must be on the same device, got ",
           queries.device(), " and ", points.device());
  PF_CHECK_VALUE(k > 0, op, "k must be > 0, got ", k);
  check_lengths(queries_lengths, op, "queries_lengths", queries.size(0), queries.device());
  check_lengths(points_lengths, op, "points_lengths", queries.size(0), queries.device());
}

}  // namespace pointfusion
