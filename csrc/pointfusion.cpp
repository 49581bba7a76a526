// Every schema of the pointfusion op library, in one place (house_style §3.1): the API surface in one diff.
// Backends register in csrc/cpu/*_cpu.cpp and csrc/cuda/*_cuda.cpp; fake kernels and autograd in pointfusion/ops.
#include <torch/library.h>

TORCH_LIBRARY(pointfusion, m) {
  // Using the .so without the Python package (which holds the fake kernels and autograd) fails clearly.
  m.set_python_module("pointfusion.ops");
  // kNN over padded, variable-length clouds; see include/pointfusion/ops.h.
  m.def("knn(Tensor queries, Tensor points, Tensor? queries_lengths, Tensor? points_lengths, int k)"
        " -> (Tensor dist, Tensor idx)");
}
