// Shared definitions for code compiled by both the host compiler and nvcc. No torch headers here: the CUDA
// kernels include this file and must build without a CUDA build of torch (house_style §4.1).
#pragma once

#if defined(__CUDACC__)
#define PF_HOST_DEVICE __host__ __device__
#else
#define PF_HOST_DEVICE
#endif

#include <cstdint>
