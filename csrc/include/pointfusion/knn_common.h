// k-nearest-neighbour maths shared by the CPU kernel (knn_cpu.cpp) and the CUDA kernels (knn_kernel.cu).
//
// Ordering rule, identical on every backend: neighbours are sorted by squared distance, ties broken by the
// lower point index. Every kernel visits candidates in increasing point index and inserts with a strict `<`
// on the distance, so an equal-distance candidate never displaces an earlier (lower-index) one; this gives
// the tie rule without comparing indices.
//
// Invalid candidates (non-finite coordinates, padding) carry a NaN distance: `NaN < x` is false, so they are
// never inserted. A finite pair whose squared distance overflows to +inf is likewise never inserted.
#pragma once

#include "pointfusion/common.h"

namespace pointfusion {

// Squared Euclidean distance between a[0:D] and b[0:D] with explicit differences (never |a|^2 - 2ab + |b|^2,
// which cancels catastrophically for nearby points far from the origin).
template <typename T>
PF_HOST_DEVICE inline T knn_sq_dist(const T* a, const T* b, int64_t D) {
  T acc = T(0);
  for (int64_t d = 0; d < D; ++d) {
    const T diff = a[d] - b[d];
    acc += diff * diff;
  }
  return acc;
}

// Insert (d, i) into the ascending list dist[0:k], idx[0:k] if it belongs there; O(k) shift. Runtime k.
template <typename T, typename I>
PF_HOST_DEVICE inline void knn_insert(T* dist, I* idx, int64_t k, T d, I i) {
  if (!(d < dist[k - 1])) return;
  int64_t j = k - 1;
  while (j > 0 && d < dist[j - 1]) {
    dist[j] = dist[j - 1];
    idx[j] = idx[j - 1];
    --j;
  }
  dist[j] = d;
  idx[j] = i;
}

// The same insertion for a compile-time list length KB, written so that every array index is a compile-time
// constant once unrolled: the lists stay in registers on the GPU. Branch-free apart from the first test.
template <int KB, typename T, typename I>
PF_HOST_DEVICE inline void knn_insert_fixed(T (&dist)[KB], I (&idx)[KB], T d, I i) {
  if (!(d < dist[KB - 1])) return;
#if defined(__CUDACC__)
#pragma unroll
#endif
  for (int j = KB - 1; j > 0; --j) {
    // Entry j becomes: entry j-1 if the new one goes before j-1; else the new one if it goes before j.
    const bool before_prev = d < dist[j - 1];
    const bool before_cur = d < dist[j];
    const T nd = before_prev ? dist[j - 1] : (before_cur ? d : dist[j]);
    const I ni = before_prev ? idx[j - 1] : (before_cur ? i : idx[j]);
    dist[j] = nd;
    idx[j] = ni;
  }
  if (d < dist[0]) {
    dist[0] = d;
    idx[0] = i;
  }
}

}  // namespace pointfusion
