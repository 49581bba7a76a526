// Every schema of the pointfusion op library, in one place (house_style §3.1): the API surface in one diff.
// Backends register in csrc/cpu/*_cpu.cpp and csrc/cuda/*_cuda.cpp; fake kernels and autograd in pointfusion/ops/
// (one module per op, so no m.set_python_module: torch allows a single module per library).
#include <torch/library.h>

TORCH_LIBRARY(pointfusion, m) {
  // kNN over padded, variable-length clouds; see include/pointfusion/ops.h.
  m.def("knn(Tensor queries, Tensor points, Tensor? queries_lengths, Tensor? points_lengths, int k)"
        " -> (Tensor dist, Tensor idx)");
}
