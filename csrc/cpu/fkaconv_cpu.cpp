// CPU kernels of the fkaconv ops (stats, aggregate and their backward ops) and their registration.
//
// Parallel over rows (support points). A row keeps its per-entry intermediates in a small scratch (K x S
// values each); nothing per entry outlives the row. Parameter gradients are summed per chunk of
// kRowsPerChunk rows of one sample into a partial row, and the partials are summed in ATen afterwards: the
// chunking does not depend on the thread count, so results are the same for any number of threads.
// grad_x is a second pass, parallel over (sample, channel block), each task scanning the entries in order:
// deterministic without atomics.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cstring>
#include <vector>

#include "pointfusion/checks.h"
#include "pointfusion/fkaconv_args.h"
#include "pointfusion/fkaconv_common.h"
#include "pointfusion/ops.h"

namespace pointfusion {
namespace {

constexpr int64_t kRowsPerChunk = 16;   // rows per parameter-gradient partial
constexpr int64_t kRowGrain = 16;       // rows per parallel task in the forward kernels
constexpr int64_t kChannelBlock = 64;   // channels per task of the grad_x pass

// Weights in both layouts: transposed (input-major) for the forward layers, as given for the backward.
template <typename T>
struct Weights {
  const T* fc1;    // [S, 3]
  const T* fc2;    // [S, 2S]
  const T* fc3;    // [S, 2S], nullptr for the stats ops
  const T* fc1t;   // [3, S]
  const T* fc2t;   // [2S, S]
  const T* fc3t;   // [2S, S], nullptr for the stats ops
  const T* norm1;  // [B, 3, S]
  const T* norm2;  // [B, 3, S], nullptr for the stats ops
  int64_t S;
};

// y[i] += a * x[i]; restrict parameters (kept through inlining) let the compiler vectorise it.
template <typename T, typename NI>
inline void axpy(NI n_, T a, const T* __restrict__ x, T* __restrict__ y) {
  const int64_t n = n_;
  for (int64_t i = 0; i < n; ++i) y[i] += a * x[i];
}

// The three products with the features and the pooled layers' weight gradients are register-tiled on SIMD
// vectors of kLanes<T> values: GCC/Clang vectors of 32 bytes (docs/build.md, rule 4), one ymm register on AVX2
// and AVX-512, two xmm on the baseline clone; wider generic vectors are lowered through the stack on AVX2.
// Arithmetic on them is lane-wise with the scalar code's operations and order (each output summed over entries
// k, then s, as the references sum it; no fused multiply-adds), so results are bit-identical to plain loops.
// Plain loops were slower: with the kernel-size loops unrolled, GCC vectorised the channel loop instead, with
// horizontal sums. The helpers are always inlined: no vector crosses a call, so -Wpsabi's ABI note does not apply.
#pragma GCC diagnostic ignored "-Wpsabi"
template <typename T>
struct Vec32 {
  typedef T type __attribute__((vector_size(32)));
};
template <typename T>
using Vec = typename Vec32<T>::type;
template <typename T>
constexpr int kLanes = 32 / int(sizeof(T));
template <typename T>
__attribute__((always_inline)) inline Vec<T> vload(const T* p) {
  Vec<T> v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
template <typename T>
__attribute__((always_inline)) inline void vstore(T* p, const Vec<T>& v) {
  std::memcpy(p, &v, sizeof v);
}

// F[s, c] = sum_k A[k, s] xs[k][c] over the valid entries (xs[k] == nullptr: invalid), each summed over k in
// order. Tiled over channels (one vector) and kernel elements (SB at a time, SB accumulators: half of AVX2's ymm
// registers), so that each feature tile loaded serves SB elements; the last partial channel tile takes a plain loop.
//   a [K, S], xs [K] row pointers into x; out f [S, Cin], zeros on entry
template <int SB, typename T>
inline void aggregate_tile(int64_t S, int64_t s0, int64_t K, const T* a, const T* const* xs, int64_t Cin, int64_t c0,
                           T* f) {
  Vec<T> acc[SB];
  PF_UNROLL
  for (int i = 0; i < SB; ++i) acc[i] = Vec<T>{};
  for (int64_t k = 0; k < K; ++k) {
    if (xs[k] == nullptr) continue;
    const Vec<T> xv = vload(xs[k] + c0);
    const T* ak = a + k * S + s0;
    PF_UNROLL
    for (int i = 0; i < SB; ++i) acc[i] += xv * ak[i];
  }
  PF_UNROLL
  for (int i = 0; i < SB; ++i) vstore(f + (s0 + i) * Cin + c0, acc[i]);
}

template <typename T, typename SI>
inline void aggregate_features(SI S_, int64_t K, const T* a, const T* const* xs, int64_t Cin, T* f) {
  const int S = S_;
  constexpr int W = kLanes<T>;
  int64_t c0 = 0;
  for (; c0 + W <= Cin; c0 += W) {
    int s0 = 0;
    for (; s0 + 8 <= S; s0 += 8) aggregate_tile<8>(S, s0, K, a, xs, Cin, c0, f);
    for (; s0 < S; ++s0) aggregate_tile<1>(S, s0, K, a, xs, Cin, c0, f);
  }
  if (c0 == Cin) return;
  for (int64_t k = 0; k < K; ++k) {
    if (xs[k] == nullptr) continue;
    for (int s = 0; s < S; ++s) axpy(Cin - c0, a[k * S + s], xs[k] + c0, f + s * Cin + c0);
  }
}

// True for a compile-time kernel size (FixedInt), whose per-entry loops the tiled paths below spell out.
template <typename SI>
constexpr bool kFixedS = false;
template <int V>
constexpr bool kFixedS<FixedInt<V>> = true;
// True where the tiled paths apply: a compile-time S that is a multiple of the lanes, kNV<T, SI> vectors per row.
template <typename T, typename SI>
constexpr bool kVecS = kFixedS<SI> && FkaCap<SI>::value % kLanes<T> == 0;
template <typename T, typename SI>
constexpr int kNV = FkaCap<SI>::value / kLanes<T>;

// The tiled path of grad_alignment: E entries at once, NV tiles of S each, so that every tile of gft loaded
// serves E entries.   gft [Cin, S], x [E] feature rows; out ga [E] rows of S
template <int E, int NV, typename T>
inline void grad_alignment_tile(const T* gft, const T* const* x, int64_t Cin, T* const* ga) {
  constexpr int W = kLanes<T>, S = NV * W;
  Vec<T> acc[E][NV];
  PF_UNROLL
  for (int e = 0; e < E; ++e) {
    PF_UNROLL
    for (int v = 0; v < NV; ++v) acc[e][v] = Vec<T>{};
  }
  for (int64_t c = 0; c < Cin; ++c) {
    Vec<T> g[NV];
    PF_UNROLL
    for (int v = 0; v < NV; ++v) g[v] = vload(gft + c * S + v * W);
    PF_UNROLL
    for (int e = 0; e < E; ++e) {
      const T xc = x[e][c];
      PF_UNROLL
      for (int v = 0; v < NV; ++v) acc[e][v] += g[v] * xc;
    }
  }
  PF_UNROLL
  for (int e = 0; e < E; ++e) {
    PF_UNROLL
    for (int v = 0; v < NV; ++v) vstore(ga[e] + v * W, acc[e][v]);
  }
}

// ga[k, s] = sum_c gft[c, s] xs[k][c]: every entry's gradient of A, from the row's grad_F transposed; zero at
// the invalid entries (xs[k] == nullptr). Each output is summed over c in order. A compile-time S that is a
// multiple of the lanes takes the tiled path (the valid entries a few at a time, listed in `order`), any other
// S a plain loop (one multiply-add of S lanes per channel, no horizontal sums).
//   gft [Cin, S], xs [K]; out ga [K, S]; scratch order [K]
template <typename T, typename SI>
inline void grad_alignment(SI S_, int64_t K, const T* gft, const T* const* xs, int64_t Cin, T* ga, int64_t* order) {
  const int S = S_;
  int64_t n = 0;
  for (int64_t k = 0; k < K; ++k) {
    if (xs[k] != nullptr) {
      order[n++] = k;
    } else {
      for (int s = 0; s < S; ++s) ga[k * S + s] = T(0);
    }
  }
  if constexpr (kVecS<T, SI>) {
    constexpr int NV = kNV<T, SI>;
    constexpr int E = NV >= 8 ? 1 : 8 / NV;  // at most 8 accumulators: half of AVX2's 16 ymm registers
    int64_t i = 0;
    for (; i + E <= n; i += E) {
      const T* x[E];
      T* out[E];
      for (int e = 0; e < E; ++e) {
        x[e] = xs[order[i + e]];
        out[e] = ga + order[i + e] * S;
      }
      grad_alignment_tile<E, NV>(gft, x, Cin, out);
    }
    for (; i < n; ++i) {
      const T* x[1] = {xs[order[i]]};
      T* out[1] = {ga + order[i] * S};
      grad_alignment_tile<1, NV>(gft, x, Cin, out);
    }
  } else {
    for (int64_t i = 0; i < n; ++i) {
      const T* xr = xs[order[i]];
      T* g_out = ga + order[i] * S;
      T acc[FkaCap<SI>::value];
      for (int s = 0; s < S; ++s) acc[s] = T(0);
      for (int64_t c = 0; c < Cin; ++c) {
        const T xc = xr[c];
        const T* g = gft + c * S;
        for (int s = 0; s < S; ++s) acc[s] += g[s] * xc;
      }
      for (int s = 0; s < S; ++s) g_out[s] = acc[s];
    }
  }
}

// gx[c] += sum_s a[s] gf[s, c] for c in [c0, c1): one entry's contribution to grad_x, summed over s in order.
// Four tiles at a time (independent accumulators), then single tiles, then a scalar tail.
template <typename T>
inline void grad_features(int64_t S, const T* a, const T* gf, int64_t Cin, int64_t c0, int64_t c1, T* gx) {
  constexpr int W = kLanes<T>;
  int64_t c = c0;
  for (; c + 4 * W <= c1; c += 4 * W) {
    Vec<T> acc[4];
    PF_UNROLL
    for (int i = 0; i < 4; ++i) acc[i] = vload(gx + c + i * W);
    for (int64_t s = 0; s < S; ++s) {
      const T as = a[s];
      const T* g = gf + s * Cin + c;
      PF_UNROLL
      for (int i = 0; i < 4; ++i) acc[i] += vload(g + i * W) * as;
    }
    PF_UNROLL
    for (int i = 0; i < 4; ++i) vstore(gx + c + i * W, acc[i]);
  }
  for (; c + W <= c1; c += W) {
    Vec<T> acc = vload(gx + c);
    for (int64_t s = 0; s < S; ++s) acc += vload(gf + s * Cin + c) * a[s];
    vstore(gx + c, acc);
  }
  for (; c < c1; ++c) {
    T v = gx[c];
    for (int64_t s = 0; s < S; ++s) v += a[s] * gf[s * Cin + c];
    gx[c] = v;
  }
}

// Calls f(S) with S = 16 as a compile-time constant (fully unrolled per-entry loops), else as a runtime int.
template <typename F>
void dispatch_kernel_size(int64_t S, F&& f) {
  if (S == 16) {
    f(FixedInt<16>{});
  } else {
    f(int(S));
  }
}

// The intermediates of one row (forward and backward), [K, S] unless noted.
template <typename T>
struct Row {
  int64_t K, S, n_valid = 0;
  std::vector<T> u, w;              // [K, 3], [K]: zero at invalid entries
  std::vector<char> valid;          // [K]
  std::vector<T> z1, h1, z2, h2, z3, a;
  std::vector<T> g1, g2, c2, c3;    // [S] pools and pool constants
  std::vector<int64_t> am1, am2;    // [S] argmax entry of each pool
  std::vector<T> gz3, gh, gz, gw;   // backward: grad z3, grad h (layer 2, then 1), grad z (2, then 1); gw [K]
  std::vector<T> G, gg;             // [S] sum_k of a grad z, grad of a pool
  std::vector<const T*> xs;         // [K] feature rows of the valid entries (nullptr: invalid)
  std::vector<T> gft;               // [Cin, S] the row's grad_F transposed (aggregate backward)
  std::vector<T> ga;                // [K, S] grad A (aggregate backward)
  std::vector<int64_t> order;       // [K] the valid entries (aggregate backward)
  Row(int64_t K_, int64_t S_, int64_t Cin = 0)
      : K(K_), S(S_), u(K_ * 3), w(K_), valid(K_), z1(K_ * S_), h1(K_ * S_), z2(K_ * S_), h2(K_ * S_), z3(K_ * S_),
        a(K_ * S_), g1(S_), g2(S_), c2(S_), c3(S_), am1(S_), am2(S_), gz3(K_ * S_), gh(K_ * S_), gz(K_ * S_), gw(K_),
        G(S_), gg(S_), xs(K_), gft(Cin * S_), ga(K_ * S_), order(K_) {}
};

template <typename T>
void load_row(Row<T>& r, const T* u, const T* w, const int64_t* idx) {
  r.n_valid = 0;
  for (int64_t k = 0; k < r.K; ++k) {
    const bool ok = idx[k] >= 0;
    r.valid[k] = ok;
    r.n_valid += ok;
    for (int d = 0; d < 3; ++d) r.u[3 * k + d] = ok ? u[3 * k + d] : T(0);
    r.w[k] = ok ? w[k] : T(0);
  }
}

// g[s] = max_k h[k, s] * w[k], am[s] its first argmax (k upwards, strict >: ties keep the lowest k).
template <typename T, typename SI>
void max_pool(SI S_, const Row<T>& r, const std::vector<T>& h, std::vector<T>& g, std::vector<int64_t>& am) {
  const int S = S_;
  T best[FkaCap<SI>::value];
  int32_t best_k[FkaCap<SI>::value];
  for (int s = 0; s < S; ++s) {
    best[s] = h[s] * r.w[0];
    best_k[s] = 0;
  }
  for (int64_t k = 1; k < r.K; ++k) {
    const T* hk = &h[k * S];
    const T wk = r.w[k];
    for (int s = 0; s < S; ++s) {
      const T v = hk[s] * wk;
      const bool better = v > best[s];
      best[s] = better ? v : best[s];
      best_k[s] = better ? int32_t(k) : best_k[s];
    }
  }
  for (int s = 0; s < S; ++s) {
    g[s] = best[s];
    am[s] = best_k[s];
  }
}

// Forward of one loaded row of sample b: up to z2 (full = false, the stats ops) or up to A (full = true).
template <typename T, typename SI>
void forward_row(SI S, Row<T>& r, const Weights<T>& p, int64_t b, bool full) {
  const T* n1 = p.norm1 + b * 3 * S;
  for (int64_t k = 0; k < r.K; ++k) fka_layer1(S, p.fc1t, n1, &r.u[3 * k], &r.z1[k * S], &r.h1[k * S]);
  max_pool(S, r, r.h1, r.g1, r.am1);
  fka_pool_const(S, p.fc2t, r.g1.data(), r.c2.data());
  const T* n2 = full ? p.norm2 + b * 3 * S : nullptr;
  for (int64_t k = 0; k < r.K; ++k) {
    fka_layer_pool(S, p.fc2t, r.c2.data(), n2, T(0), &r.h1[k * S], &r.z2[k * S], full ? &r.h2[k * S] : nullptr);
  }
  if (!full) return;
  max_pool(S, r, r.h2, r.g2, r.am2);
  fka_pool_const(S, p.fc3t, r.g2.data(), r.c3.data());
  for (int64_t k = 0; k < r.K; ++k) {
    fka_layer_pool(S, p.fc3t, r.c3.data(), static_cast<const T*>(nullptr), r.w[k], &r.h2[k * S], &r.z3[k * S],
                   &r.a[k * S]);
  }
}

// Gradient of a max-pool g[j] = h[am[j], j] * w[am[j]] with upstream gg: routed to its argmax entry.
template <typename T, typename SI>
void route_pool(SI S, Row<T>& r, const std::vector<T>& h, const std::vector<int64_t>& am) {
  for (int j = 0; j < S; ++j) {
    const int64_t k = am[j];
    r.gh[k * S + j] += r.gg[j] * r.w[k];
    r.gw[k] += r.gg[j] * h[k * S + j];
  }
}

// acc[s * 2S + j] += sum_k gz[k, s] * h[k, j] and acc[s * 2S + S + j] += G[s] * g[j], with G = sum_k gz
// (left in r.G): the weight gradient of a pooled layer.
template <typename T, typename SI>
void acc_pooled_layer(SI S_, Row<T>& r, const std::vector<T>& gz, const std::vector<T>& h, const std::vector<T>& g,
                      T* acc) {
  const int S = S_;
  T G[FkaCap<SI>::value];
  for (int s = 0; s < S; ++s) G[s] = T(0);
  for (int64_t k = 0; k < r.K; ++k) {
    for (int s = 0; s < S; ++s) G[s] += gz[k * S + s];
  }
  if constexpr (kVecS<T, SI>) {
    // s outermost (the rows of acc are independent), SB rows (four vectors) of accumulators in registers across
    // the entries: the same sums in the same order as the plain loop below, without a store and reload per entry.
    constexpr int NV = kNV<T, SI>, SB = NV >= 4 ? 1 : 4 / NV;
    static_assert(FkaCap<SI>::value % SB == 0);
    for (int s0 = 0; s0 < S; s0 += SB) {
      Vec<T> a[SB][NV];
      PF_UNROLL
      for (int i = 0; i < SB; ++i) {
        PF_UNROLL
        for (int v = 0; v < NV; ++v) a[i][v] = vload(acc + (s0 + i) * 2 * S + v * kLanes<T>);
      }
      for (int64_t k = 0; k < r.K; ++k) {
        Vec<T> hk[NV];
        PF_UNROLL
        for (int v = 0; v < NV; ++v) hk[v] = vload(&h[k * S + v * kLanes<T>]);
        PF_UNROLL
        for (int i = 0; i < SB; ++i) {
          const T gzs = gz[k * S + s0 + i];
          PF_UNROLL
          for (int v = 0; v < NV; ++v) a[i][v] += hk[v] * gzs;
        }
      }
      PF_UNROLL
      for (int i = 0; i < SB; ++i) {
        PF_UNROLL
        for (int v = 0; v < NV; ++v) vstore(acc + (s0 + i) * 2 * S + v * kLanes<T>, a[i][v]);
      }
    }
  } else {
    for (int64_t k = 0; k < r.K; ++k) {
      for (int s = 0; s < S; ++s) axpy(S, gz[k * S + s], &h[k * S], acc + s * 2 * S);
    }
  }
  for (int s = 0; s < S; ++s) {
    axpy(S_, G[s], g.data(), acc + s * 2 * S + S);
    r.G[s] = G[s];
  }
}

// Backward of a normalised layer (relu(norm(z))) given r.gh: accumulates the norm gradient (mean, scale,
// shift) into acc [3, S] and leaves grad z in r.gz.
template <typename T, typename SI>
void norm_backward(SI S_, Row<T>& r, const T* norm, const std::vector<T>& z, T* acc) {
  const int S = S_;
  constexpr int cap = FkaCap<SI>::value;
  T g_mean[cap], g_scale[cap], g_shift[cap];
  for (int s = 0; s < S; ++s) g_mean[s] = g_scale[s] = g_shift[s] = T(0);
  for (int64_t k = 0; k < r.K; ++k) {
    T gp[cap];
    fka_norm_relu_backward(S_, norm, &z[k * S], &r.gh[k * S], gp);
    const T* zk = &z[k * S];
    for (int s = 0; s < S; ++s) {
      g_mean[s] -= gp[s] * norm[S + s];
      g_scale[s] += gp[s] * (zk[s] - norm[s]);
      g_shift[s] += gp[s];
    }
    T* gzk = &r.gz[k * S];
    for (int s = 0; s < S; ++s) gzk[s] = gp[s] * norm[S + s];
  }
  for (int s = 0; s < S; ++s) {
    acc[s] += g_mean[s];
    acc[S + s] += g_scale[s];
    acc[2 * S + s] += g_shift[s];
  }
}

// Layers 2 (from r.gz = grad z2) and 1 of the backward of one row, then grad_u/grad_w of its entries.
template <typename T, typename SI>
void backward_layers_1_2(SI S, Row<T>& r, const Weights<T>& p, int64_t b, const FkaParamLayout& L, T* acc, T* gu,
                         T* gw) {
  const int64_t K = r.K;
  acc_pooled_layer(S, r, r.gz, r.h1, r.g1, acc + L.fc2);
  std::fill(r.gh.begin(), r.gh.end(), T(0));
  for (int64_t k = 0; k < K; ++k) fka_linear_t_acc(S, S, p.fc2, 2 * S, 0, &r.gz[k * S], &r.gh[k * S]);
  std::fill(r.gg.begin(), r.gg.end(), T(0));
  fka_linear_t_acc(S, S, p.fc2, 2 * S, S, r.G.data(), r.gg.data());
  route_pool(S, r, r.h1, r.am1);
  norm_backward(S, r, p.norm1 + b * 3 * S, r.z1, acc + L.norm1);
  T g_fc1[3][FkaCap<SI>::value];  // transposed, [3, S]: vectorised over s
  if constexpr (kVecS<T, SI>) {  // the same sums, in registers across the entries
    constexpr int NV = kNV<T, SI>, W = kLanes<T>;
    Vec<T> g[3][NV];
    for (int d = 0; d < 3; ++d) {
      for (int v = 0; v < NV; ++v) g[d][v] = Vec<T>{};
    }
    for (int64_t k = 0; k < K; ++k) {
      PF_UNROLL
      for (int v = 0; v < NV; ++v) {
        const Vec<T> gz = vload(&r.gz[k * S + v * W]);
        PF_UNROLL
        for (int d = 0; d < 3; ++d) g[d][v] += gz * r.u[3 * k + d];
      }
    }
    for (int d = 0; d < 3; ++d) {
      for (int v = 0; v < NV; ++v) vstore(g_fc1[d] + v * W, g[d][v]);
    }
  } else {
    for (int d = 0; d < 3; ++d) {
      for (int s = 0; s < S; ++s) g_fc1[d][s] = T(0);
    }
    for (int64_t k = 0; k < K; ++k) {
      for (int d = 0; d < 3; ++d) axpy(S, r.u[3 * k + d], &r.gz[k * S], g_fc1[d]);
    }
  }
  for (int64_t k = 0; k < K; ++k) {
    T g3[3] = {T(0), T(0), T(0)};
    fka_linear_t_acc(S, 3, p.fc1, 3, 0, &r.gz[k * S], g3);
    for (int d = 0; d < 3; ++d) gu[3 * k + d] = r.valid[k] ? g3[d] : T(0);
    gw[k] = r.valid[k] ? r.gw[k] : T(0);
  }
  for (int s = 0; s < S; ++s) {
    for (int d = 0; d < 3; ++d) acc[L.fc1 + 3 * s + d] += g_fc1[d][s];
  }
}

// The CPU kernels' limit (FkaLimits of fkaconv_args.h): S up to kFkaMaxS, any B.
void check_cpu_limits(const char* op, int64_t /*B*/, int64_t S) {
  PF_CHECK(S <= kFkaMaxS, op, "the CPU kernels support S <= ", kFkaMaxS, " kernel elements, got S = ", S);
}

// The pointers and sizes of one kernel call (unused pointers are nullptr; shapes as in include/pointfusion/ops.h):
// those both backends read, plus the weights in both layouts, grad_x [B, N, Cin] and the partials' chunking.
template <typename T>
struct Job : FkaKernelArgs<T> {
  Weights<T> p;
  T* grad_x;
  int64_t S, chunks;
};

// The workers run one parallel task each. They are flattened (every helper inlined) and compiled for AVX-512,
// AVX2 + FMA and the baseline ISA, picked at load time (GCC function multiversioning): one build runs
// everywhere, at the width of the machine.
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 12 && defined(__x86_64__) && defined(__linux__)
#define PF_CPU_CLONES __attribute__((flatten, target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define PF_CPU_CLONES
#endif

// Stats forward of rows [begin, end): per row the mean and m2 of z2 over its valid entries.
template <typename T, typename SI>
PF_CPU_CLONES void stats_rows(const Job<T>& j, SI S, int64_t begin, int64_t end) {
  const int64_t K = j.K;
  Row<T> r(K, S);
  for (int64_t row = begin; row < end; ++row) {
    load_row(r, j.u + row * K * 3, j.w + row * K, j.idx + row * K);
    if (r.n_valid == 0) continue;
    forward_row(S, r, j.p, row / j.M, false);
    T* mu = j.out_mean + row * S;
    T* sq = j.out_m2 + row * S;
    for (int64_t k = 0; k < K; ++k) {
      if (!r.valid[k]) continue;
      for (int s = 0; s < S; ++s) mu[s] += r.z2[k * S + s];
    }
    for (int s = 0; s < S; ++s) mu[s] /= T(r.n_valid);
    for (int64_t k = 0; k < K; ++k) {
      if (!r.valid[k]) continue;
      for (int s = 0; s < S; ++s) {
        const T d = r.z2[k * S + s] - mu[s];
        sq[s] += d * d;
      }
    }
  }
}

// Aggregate forward of rows [begin, end): F[s, c] = sum_k A[k, s] x[idx_k, c].
template <typename T, typename SI>
PF_CPU_CLONES void aggregate_rows(const Job<T>& j, SI S, int64_t begin, int64_t end) {
  const int64_t K = j.K, Cin = j.Cin;
  Row<T> r(K, S);
  for (int64_t row = begin; row < end; ++row) {
    const int64_t b = row / j.M;
    const int64_t* ids = j.idx + row * K;
    load_row(r, j.u + row * K * 3, j.w + row * K, ids);
    if (r.n_valid == 0) continue;
    forward_row(S, r, j.p, b, true);
    for (int64_t k = 0; k < K; ++k) r.xs[k] = r.valid[k] ? j.x + (b * j.N + ids[k]) * Cin : nullptr;
    aggregate_features(S, K, r.a.data(), r.xs.data(), Cin, j.out_F + row * S * Cin);
  }
}

// Backward of the chunks [begin, end) (chunk = kRowsPerChunk rows of one sample, one partial row each): the
// stats backward (kAggregate = false) or the aggregate backward, which also stores A for the grad_x pass.
template <bool kAggregate, typename T, typename SI>
PF_CPU_CLONES void backward_chunks(const Job<T>& j, SI S, int64_t begin, int64_t end) {
  const int64_t K = j.K, M = j.M, Cin = j.Cin, N = j.N;
  const FkaParamLayout L = fka_param_layout(S);
  Row<T> r(K, S, kAggregate ? Cin : 0);
  for (int64_t task = begin; task < end; ++task) {
    const int64_t b = task / j.chunks, c = task % j.chunks;
    T* acc = j.partial + task * L.size;
    for (int64_t m = c * kRowsPerChunk; m < std::min(M, (c + 1) * kRowsPerChunk); ++m) {
      const int64_t row = b * M + m;
      const int64_t* ids = j.idx + row * K;
      load_row(r, j.u + row * K * 3, j.w + row * K, ids);
      if (r.n_valid == 0) continue;
      forward_row(S, r, j.p, b, kAggregate);
      std::fill(r.gw.begin(), r.gw.end(), T(0));
      if constexpr (kAggregate) {
        std::copy(r.a.begin(), r.a.end(), j.align + row * K * S);
        // grad A = grad_F . x_gathered^T, then through A = relu(z3) * w.
        const T* gf = j.grad_F + row * S * Cin;
        for (int s = 0; s < S; ++s) {
          for (int64_t c = 0; c < Cin; ++c) r.gft[c * S + s] = gf[s * Cin + c];
        }
        for (int64_t k = 0; k < K; ++k) r.xs[k] = r.valid[k] ? j.x + (b * N + ids[k]) * Cin : nullptr;
        grad_alignment(S, K, r.gft.data(), r.xs.data(), Cin, r.ga.data(), r.order.data());
        for (int64_t k = 0; k < K; ++k) {
          const T* ga = &r.ga[k * S];
          for (int s = 0; s < S; ++s) {
            const T z = r.z3[k * S + s];
            r.gw[k] += ga[s] * fka_relu(z);
            r.gz3[k * S + s] = z > T(0) ? ga[s] * r.w[k] : T(0);
          }
        }
        // Layer 3 (pooled on layer 2), then through norm 2.
        acc_pooled_layer(S, r, r.gz3, r.h2, r.g2, acc + L.fc3);
        std::fill(r.gh.begin(), r.gh.end(), T(0));
        for (int64_t k = 0; k < K; ++k) fka_linear_t_acc(S, S, j.p.fc3, 2 * S, 0, &r.gz3[k * S], &r.gh[k * S]);
        std::fill(r.gg.begin(), r.gg.end(), T(0));
        fka_linear_t_acc(S, S, j.p.fc3, 2 * S, S, r.G.data(), r.gg.data());
        route_pool(S, r, r.h2, r.am2);
        norm_backward(S, r, j.p.norm2 + b * 3 * S, r.z2, acc + L.norm2);
      } else {
        // mean = sum z2 / n and m2 = sum (z2 - mean)^2 over the valid entries; sum (z2 - mean) = 0.
        const T* gm = j.grad_mean + row * S;
        const T* gs = j.grad_m2 + row * S;
        const T* mu = j.mean + row * S;
        for (int64_t k = 0; k < K; ++k) {
          for (int s = 0; s < S; ++s) {
            r.gz[k * S + s] = r.valid[k] ? gm[s] / T(r.n_valid) + T(2) * gs[s] * (r.z2[k * S + s] - mu[s]) : T(0);
          }
        }
      }
      backward_layers_1_2(S, r, j.p, b, L, acc, j.grad_u + row * K * 3, j.grad_w + row * K);
    }
  }
}

// grad_x of the tasks [begin, end) (task = sample x block of kChannelBlock channels): for every entry (m, k) in
// order, grad_x[b, idx, c] += sum_s A[b, m, k, s] grad_F[b, m, s, c].
template <typename T>
PF_CPU_CLONES void grad_x_tasks(const Job<T>& j, int64_t begin, int64_t end) {
  const int64_t K = j.K, M = j.M, S = j.S, Cin = j.Cin;
  const int64_t cblocks = (Cin + kChannelBlock - 1) / kChannelBlock;
  for (int64_t task = begin; task < end; ++task) {
    const int64_t b = task / cblocks;
    const int64_t c0 = (task % cblocks) * kChannelBlock, c1 = std::min(Cin, c0 + kChannelBlock);
    for (int64_t m = 0; m < M; ++m) {
      const int64_t row = b * M + m;
      const T* gf = j.grad_F + row * S * Cin;
      for (int64_t k = 0; k < K; ++k) {
        const int64_t n = j.idx[row * K + k];
        if (n < 0) continue;
        grad_features(S, j.align + (row * K + k) * S, gf, Cin, c0, c1, j.grad_x + (b * j.N + n) * Cin);
      }
    }
  }
}

// The kernels' view of one call (fkaconv_kernel_args) and the CPU's own fields.
template <typename T>
Job<T> job_of(const FkaconvArgs& a, const at::Tensor& partial = at::Tensor()) {
  Job<T> j{fkaconv_kernel_args<T>(a, partial)};
  j.p = Weights<T>{j.fc1, j.fc2, j.fc3, j.fc1t, j.fc2t, j.fc3t, j.norm1, j.norm2, a.S};
  j.grad_x = a.grad_x.defined() ? a.grad_x.data_ptr<T>() : nullptr;
  j.S = a.S;
  j.chunks = (a.M + kRowsPerChunk - 1) / kRowsPerChunk;
  return j;
}

// The forward kernels of a non-empty call: the stats rows, or (kAggregate) the aggregate rows.
template <bool kAggregate>
void run_forward(const FkaconvArgs& a) {
  constexpr const char* name = kAggregate ? "pointfusion::fkaconv_aggregate_cpu" : "pointfusion::fkaconv_stats_cpu";
  AT_DISPATCH_FLOATING_TYPES(a.u.scalar_type(), name, [&] {
    const Job<scalar_t> j = job_of<scalar_t>(a);
    dispatch_kernel_size(a.S, [&](auto SS) {
      at::parallel_for(0, a.B * a.M, kRowGrain, [&](int64_t begin, int64_t end) {
        if constexpr (kAggregate) {
          aggregate_rows(j, SS, begin, end);
        } else {
          stats_rows(j, SS, begin, end);
        }
      });
    });
  });
}

// The backward kernels of a call (none when it is empty), with the aggregate backward's grad_x pass; returns the
// parameter-gradient partials.
template <bool kAggregate>
at::Tensor run_backward(const FkaconvArgs& a) {
  constexpr const char* name =
      kAggregate ? "pointfusion::fkaconv_aggregate_backward_cpu" : "pointfusion::fkaconv_stats_backward_cpu";
  const at::Tensor partial = a.partials(kRowsPerChunk);
  if (a.empty) return partial;
  AT_DISPATCH_FLOATING_TYPES(a.u.scalar_type(), name, [&] {
    const Job<scalar_t> j = job_of<scalar_t>(a, partial);
    dispatch_kernel_size(a.S, [&](auto SS) {
      at::parallel_for(0, a.B * j.chunks, 1,
                       [&](int64_t begin, int64_t end) { backward_chunks<kAggregate>(j, SS, begin, end); });
    });
    if constexpr (kAggregate) {
      const int64_t cblocks = (a.Cin + kChannelBlock - 1) / kChannelBlock;
      at::parallel_for(0, a.B * cblocks, 1, [&](int64_t begin, int64_t end) { grad_x_tasks(j, begin, end); });
    }
  });
  return partial;
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> fkaconv_stats_cpu(const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                                     const at::Tensor& fc1, const at::Tensor& norm1,
                                                     const at::Tensor& fc2) {
  const FkaconvArgs a = fkaconv_stats_args(u, w, idx, fc1, norm1, fc2, c10::DeviceType::CPU, check_cpu_limits);
  if (!a.empty) run_forward<false>(a);
  return {a.out_mean, a.out_m2};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> fkaconv_stats_backward_cpu(
    const at::Tensor& grad_mean, const at::Tensor& grad_m2, const at::Tensor& mean, const at::Tensor& u,
    const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2) {
  const FkaconvArgs a = fkaconv_stats_backward_args(grad_mean, grad_m2, mean, u, w, idx, fc1, norm1, fc2,
                                                    c10::DeviceType::CPU, check_cpu_limits);
  return a.stats_backward_result(run_backward<false>(a));
}

at::Tensor fkaconv_aggregate_cpu(const at::Tensor& x, const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                 const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                 const at::Tensor& norm2, const at::Tensor& fc3) {
  const FkaconvArgs a =
      fkaconv_aggregate_args(x, u, w, idx, fc1, norm1, fc2, norm2, fc3, c10::DeviceType::CPU, check_cpu_limits);
  if (!a.empty) run_forward<true>(a);
  return a.out_F;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
fkaconv_aggregate_backward_cpu(const at::Tensor& grad_F, const at::Tensor& x, const at::Tensor& u, const at::Tensor& w,
                               const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1,
                               const at::Tensor& fc2, const at::Tensor& norm2, const at::Tensor& fc3) {
  const FkaconvArgs a = fkaconv_aggregate_backward_args(grad_F, x, u, w, idx, fc1, norm1, fc2, norm2, fc3,
                                                        c10::DeviceType::CPU, check_cpu_limits);
  return a.aggregate_backward_result(run_backward<true>(a));
}

TORCH_LIBRARY_IMPL(pointfusion, CPU, m) {
  m.impl("fkaconv_stats", &fkaconv_stats_cpu);
  m.impl("_fkaconv_stats_backward", &fkaconv_stats_backward_cpu);
  m.impl("fkaconv_aggregate", &fkaconv_aggregate_cpu);
  m.impl("_fkaconv_aggregate_backward", &fkaconv_aggregate_backward_cpu);
}

}  // namespace pointfusion
