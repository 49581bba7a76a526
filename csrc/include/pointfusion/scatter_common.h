// Point <-> pixel scatter/gather rules shared by the CPU kernels (scatter_cpu.cpp, projection_cpu.cpp) and the
// CUDA kernels (scatter_kernel.cu, projection_kernel.cu).
//
// A point n of batch b sits in pixel pix[b, n], a flat index into the H * W grid; -1 means "no pixel" (padding,
// behind the camera, outside the grid, non-finite). Out-of-range values are rejected by the input checks when
// they run and are treated as -1 by every kernel otherwise, so no value can make a kernel read or write out of
// bounds (docs/conventions.md, validation and error messages).
//
// Reductions visit the points of a pixel in increasing point index (the CPU loops in order, the CUDA kernels
// read stably sorted segments), with the same accumulator type, so both backends give the same bits.
#pragma once

#include "pointfusion/common.h"

namespace pointfusion {

enum class Reduce : int { Sum = 0, Mean = 1, Max = 2 };

// pix if it lies in [0, P), else -1.
PF_HOST_DEVICE inline int64_t checked_pix(int64_t pix, int64_t P) { return (pix >= 0 && pix < P) ? pix : -1; }

// max(best, v) that propagates NaN like torch.amax: once either is NaN, the result is NaN.
template <typename T>
PF_HOST_DEVICE inline T max_nan(T best, T v) {
  return (v > best || v != v) ? v : best;
}

}  // namespace pointfusion
