// Every schema of the pointfusion op library, in one place (docs/conventions.md, where an op lives): the API
// surface in one diff; pointfusion.info() lists the ops from the dispatcher, so no other list is kept. Backends
// register in csrc/cpu/*_cpu.cpp and csrc/cuda/*_cuda.cpp; fake kernels and autograd in pointfusion/ops/ (one
// module per op, so no m.set_python_module: torch allows a single module per library).
#include <torch/library.h>

TORCH_LIBRARY(pointfusion, m) {
  // kNN over padded, variable-length clouds; see include/pointfusion/ops.h.
  m.def("knn(Tensor queries, Tensor points, Tensor? queries_lengths, Tensor? points_lengths, int k)"
        " -> (Tensor dist, Tensor idx)");
  // Points <-> image grid (projection, sparse depth, scatter, gather); see include/pointfusion/ops.h.
  m.def("project_points(Tensor points, Tensor intrinsics, Tensor? extrinsics, Tensor? lengths, SymInt height,"
        " SymInt width) -> (Tensor uv, Tensor depth, Tensor pix)");
  m.def("sparse_depth(Tensor pix, Tensor depth, SymInt height, SymInt width, str reduce)"
        " -> (Tensor depth_map, Tensor mask)");
  m.def("scatter_to_image(Tensor features, Tensor pix, SymInt height, SymInt width, str reduce) -> Tensor");
  m.def("_scatter_to_image_backward(Tensor grad_out, Tensor pix, Tensor? features, Tensor? out, str reduce)"
        " -> Tensor");
  m.def("gather_from_image(Tensor image, Tensor pix) -> Tensor");
  m.def("_gather_from_image_backward(Tensor grad_out, Tensor pix, SymInt height, SymInt width) -> Tensor");
  // Dense fill of sparse depth (sector-nearest inverse-distance weighting); see include/pointfusion/ops.h and
  // docs/ops_densify.md.
  m.def("densify(Tensor uv, Tensor depth, Tensor? lengths, SymInt height, SymInt width, int sectors, float power)"
        " -> (Tensor dense, Tensor distance)");
  // FKAConv alignment MLP: layer-2 statistics per row, and the fused alignment + aggregation F = X^T A, each with
  // its backward op; see include/pointfusion/ops.h and docs/fkaconv.md.
  m.def("fkaconv_stats(Tensor u, Tensor w, Tensor idx, Tensor fc1, Tensor norm1, Tensor fc2)"
        " -> (Tensor mean, Tensor m2)");
  m.def("_fkaconv_stats_backward(Tensor grad_mean, Tensor grad_m2, Tensor mean, Tensor u, Tensor w, Tensor idx,"
        " Tensor fc1, Tensor norm1, Tensor fc2)"
        " -> (Tensor grad_u, Tensor grad_w, Tensor grad_fc1, Tensor grad_norm1, Tensor grad_fc2)");
  m.def("fkaconv_aggregate(Tensor x, Tensor u, Tensor w, Tensor idx, Tensor fc1, Tensor norm1, Tensor fc2,"
        " Tensor norm2, Tensor fc3) -> Tensor");
  m.def("_fkaconv_aggregate_backward(Tensor grad_F, Tensor x, Tensor u, Tensor w, Tensor idx, Tensor fc1,"
        " Tensor norm1, Tensor fc2, Tensor norm2, Tensor fc3)"
        " -> (Tensor grad_x, Tensor grad_u, Tensor grad_w, Tensor grad_fc1, Tensor grad_norm1, Tensor grad_fc2,"
        " Tensor grad_norm2, Tensor grad_fc3)");
}
