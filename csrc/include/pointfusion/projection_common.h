// Pinhole projection maths shared by the CPU kernels (projection_cpu.cpp) and the CUDA kernels
// (projection_kernel.cu), so that both backends put every point into the same pixel.
//
// Pixel convention: pixel centres sit at integer coordinates; pixel (i, j) covers u in [i - 0.5, i + 0.5) and
// v in [j - 0.5, j + 0.5), so a point at (u, v) lands in pixel (floor(u + 0.5), floor(v + 0.5)), flat index
// j * W + i of an H x W grid.
//
// Rounding rule: every product and sum is rounded on its own, in a fixed order (never fused into an FMA).
// nvcc contracts a * b + c by default and the x86-64 host compiler does not, so without this a point on the
// boundary of two pixels could land in different pixels on the two backends. pointfusion.reference computes
// in the same order with separate PyTorch ops, so it reproduces the kernels bit for bit.
#pragma once

#include <cmath>

#include "pointfusion/common.h"

namespace pointfusion {

// The arithmetic of the rule: on the device the round-to-nearest intrinsics (never contracted into an FMA), on the
// host plain operators (the CPU build uses -ffp-contract=off).
#if defined(__CUDA_ARCH__)
PF_HOST_DEVICE inline float pf_mul(float a, float b) { return __fmul_rn(a, b); }
PF_HOST_DEVICE inline double pf_mul(double a, double b) { return __dmul_rn(a, b); }
PF_HOST_DEVICE inline float pf_add(float a, float b) { return __fadd_rn(a, b); }
PF_HOST_DEVICE inline double pf_add(double a, double b) { return __dadd_rn(a, b); }
PF_HOST_DEVICE inline float pf_floor(float a) { return floorf(a); }
PF_HOST_DEVICE inline double pf_floor(double a) { return ::floor(a); }
template <typename T>
PF_HOST_DEVICE inline bool pf_isfinite(T a) {
  return isfinite(a);
}
#else
PF_HOST_DEVICE inline float pf_mul(float a, float b) { return a * b; }
PF_HOST_DEVICE inline double pf_mul(double a, double b) { return a * b; }
PF_HOST_DEVICE inline float pf_add(float a, float b) { return a + b; }
PF_HOST_DEVICE inline double pf_add(double a, double b) { return a + b; }
PF_HOST_DEVICE inline float pf_floor(float a) { return std::floor(a); }
PF_HOST_DEVICE inline double pf_floor(double a) { return std::floor(a); }
template <typename T>
PF_HOST_DEVICE inline bool pf_isfinite(T a) {
  return std::isfinite(a);
}
#endif

// m[0] * x + m[1] * y + m[2] * z, left to right.
template <typename T>
PF_HOST_DEVICE inline T dot3(const T* m, T x, T y, T z) {
  return pf_add(pf_add(pf_mul(m[0], x), pf_mul(m[1], y)), pf_mul(m[2], z));
}

// Projects p = (x, y, z) with the intrinsics K (row-major 3x3) after the world->camera transform E (row-major
// 4x4, only its top 3 rows are used; nullptr = identity, i.e. p already in the camera frame):
//   c = R p + t,   (q0, q1, q2) = K c,   u = q0 / q2,   v = q1 / q2,   z = c_z (the depth).
template <typename T>
PF_HOST_DEVICE inline void project_point(const T* p, const T* K, const T* E, T& u, T& v, T& z) {
  T cx = p[0], cy = p[1], cz = p[2];
  if (E != nullptr) {
    const T x = cx, y = cy, w = cz;
    cx = pf_add(dot3(E + 0, x, y, w), E[3]);
    cy = pf_add(dot3(E + 4, x, y, w), E[7]);
    cz = pf_add(dot3(E + 8, x, y, w), E[11]);
  }
  const T q2 = dot3(K + 6, cx, cy, cz);
  u = dot3(K + 0, cx, cy, cz) / q2;
  v = dot3(K + 3, cx, cy, cz) / q2;
  z = cz;
}

// Flat index of the pixel that (u, v) lands in (see the convention above), or -1 when that pixel is outside
// the H x W grid or u / v is not finite (NaN fails every comparison).
template <typename T>
PF_HOST_DEVICE inline int64_t pixel_index(T u, T v, int64_t H, int64_t W) {
  const T fu = pf_floor(pf_add(u, T(0.5)));
  const T fv = pf_floor(pf_add(v, T(0.5)));
  if (!(fu >= T(0) && fu < T(W) && fv >= T(0) && fv < T(H))) return -1;
  return int64_t(fv) * W + int64_t(fu);
}

// Projects point i = (b, n) of a padded cloud: writes its pixel (-1 for padding, a non-finite coordinate, z <= 0 or
// outside the grid), uv and depth (0 for padding and non-finite points). The whole per-point rule, shared by the
// CPU and CUDA kernels so the two cannot drift apart.
template <typename T>
PF_HOST_DEVICE inline void project_one(const T* p, bool in_length, const T* K, const T* E, int64_t H, int64_t W,
                                       int64_t* pix, T* uv, T* depth) {
  if (!(in_length && pf_isfinite(p[0]) && pf_isfinite(p[1]) && pf_isfinite(p[2]))) {
    *pix = -1;
    uv[0] = uv[1] = *depth = T(0);
    return;
  }
  T u, v, z;
  project_point(p, K, E, u, v, z);
  uv[0] = u;
  uv[1] = v;
  *depth = z;
  *pix = z > T(0) ? pixel_index(u, v, H, W) : -1;
}

// A depth a sparse depth map can hold: finite and > 0 (0 marks an empty pixel, as in KITTI's PNGs).
template <typename T>
PF_HOST_DEVICE inline bool depth_ok(T d) {
  return d > T(0) && pf_isfinite(d);
}

}  // namespace pointfusion
