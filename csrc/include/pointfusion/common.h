// Shared definitions for code compiled by both the host compiler and nvcc. No torch headers here: the CUDA
// kernels include this file and must build without a CUDA build of torch (docs/build.md, rule 1).
#pragma once

#if defined(__CUDACC__)
#define PF_HOST_DEVICE __host__ __device__
#else
#define PF_HOST_DEVICE
#endif

#include <cstdint>

namespace pointfusion {

// Blocks of `threads` threads for `work` elements of a grid-stride kernel, at most 65536 (the kernel loops past
// them). Host code of the .cu launchers.
inline unsigned grid_stride_blocks(int64_t work, int threads) {
  constexpr int64_t kMaxBlocks = int64_t(1) << 16;
  const int64_t blocks = (work + threads - 1) / threads;
  return unsigned(blocks < kMaxBlocks ? blocks : kMaxBlocks);
}

}  // namespace pointfusion
