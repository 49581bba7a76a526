// FKAConv alignment-MLP maths shared by the CPU kernels (fkaconv_cpu.cpp) and the CUDA kernels
// (fkaconv_kernel.cu): the per-neighbour forward layers, their backward pieces, the max-pool rule and the
// layout of the parameter-gradient partials. No torch headers (docs/build.md, rule 1).
//
// One support point ("row") has K neighbour entries. Per entry, with S kernel elements:
//   z1 = fc1 u                          h1 = relu((z1 - mean1) * scale1 + shift1)
//   g1 = max_k (h1 * w)                 (over the K entries of the row, broadcast back)
//   z2 = fc2[:, :S] h1 + fc2[:, S:] g1  h2 = relu((z2 - mean2) * scale2 + shift2)
//   g2 = max_k (h2 * w)
//   z3 = fc3[:, :S] h2 + fc3[:, S:] g2  A  = relu(z3) * w
// where u [3] are the centred, radius-normalised coordinates, w the distance weight, and each "norm" is a
// per-sample [3, S] block (mean, scale, shift) that the Python layer builds from the masked InstanceNorm
// statistics and affine parameters. The pooled halves fc[:, S:] g are the same for every entry of a row:
// they are computed once per row ("pool constants" c2, c3).
//
// Max-pool rule: ties go to the lowest k, like torch.max, so gradients are routed to the same entry as in
// LightConvPoint: every backend scans k upwards and replaces the best only on a strictly larger value. Invalid
// entries take part with u = 0, w = 0 (value 0), as in the reference.
//
// The functions take the kernel size as `SI S`: a plain int on the CPU (any S), FixedInt<16> on the GPU,
// where the loop bounds become compile-time constants and the per-entry arrays stay in registers.
#pragma once

#include "pointfusion/common.h"

// PF_UNROLL: full unrolling, which keeps local accumulator arrays of a compile-time S in registers.
// PF_UNROLL_EW for elementwise loops over memory: unrolled on the GPU, left to GCC's loop vectoriser on the CPU
// (it vectorises them far better when they are not unrolled first).
#if defined(__CUDACC__) || defined(__clang__)
#define PF_UNROLL _Pragma("unroll")
#define PF_UNROLL_EW _Pragma("unroll")
#elif defined(__GNUC__)
#define PF_UNROLL _Pragma("GCC unroll 16")
#define PF_UNROLL_EW
#else
#define PF_UNROLL
#define PF_UNROLL_EW
#endif

namespace pointfusion {

// A compile-time int that converts to int (the kernel size S on the GPU, and S = 16 on the CPU).
template <int V>
struct FixedInt {
  PF_HOST_DEVICE constexpr operator int() const { return V; }
};

// Largest kernel size S of the runtime-S (CPU) path; the glue checks it.
constexpr int kFkaMaxS = 64;

// Capacity of the per-entry local arrays: S itself when it is a compile-time constant (they then live in
// registers), kFkaMaxS otherwise.
template <typename SI>
struct FkaCap {
  static constexpr int value = kFkaMaxS;
};
template <int V>
struct FkaCap<FixedInt<V>> {
  static constexpr int value = V;
};

template <typename T>
PF_HOST_DEVICE inline T fka_relu(T v) {
  return v > T(0) ? v : T(0);
}

// Pre-activation of a normalised layer: (z - mean) * scale + shift, norm = [3, S] rows (mean, scale, shift).
template <typename T, typename SI>
PF_HOST_DEVICE inline T fka_norm_pre(SI S_, const T* norm, int s, T z) {
  const int S = S_;  // a plain int: GCC honours the unroll pragmas
  return (z - norm[s]) * norm[S + s] + norm[2 * S + s];
}

// Forward layers take their weights transposed, input-major (fc1t [3, S], fc2t and fc3t [2S, S]): the inner
// loops then run over s with unit stride (vectorised on the CPU), and every z[s] is still summed in input order.

// Layer 1 of one entry: z1 = fc1 u, h1 = relu(norm1(z1)).
//   fc1t [3, S], norm1 [3, S], u [3]; out z1 [S] (may be nullptr), h1 [S]
template <typename T, typename SI>
PF_HOST_DEVICE inline void fka_layer1(SI S_, const T* fc1t, const T* norm1, const T* u, T* z1, T* h1) {
  const int S = S_;  // a plain int: GCC honours the unroll pragmas
  // Locals first: the outputs may alias the inputs as far as the compiler knows, which would serialise the loop.
  const T u0 = u[0], u1 = u[1], u2 = u[2];
  T z[FkaCap<SI>::value], h[FkaCap<SI>::value];
  PF_UNROLL_EW
  for (int s = 0; s < S; ++s) {
    z[s] = fc1t[s] * u0 + fc1t[S + s] * u1 + fc1t[2 * S + s] * u2;
    h[s] = fka_relu(fka_norm_pre(S, norm1, s, z[s]));
  }
  PF_UNROLL_EW
  for (int s = 0; s < S; ++s) {
    if (z1 != nullptr) z1[s] = z[s];
    h1[s] = h[s];
  }
}

// Pool constant of a row: c = fc[:, S:] g.   fct [2S, S] (transposed), g [S]; out c [S]
template <typename T, typename SI>
PF_HOST_DEVICE inline void fka_pool_const(SI S_, const T* fct, const T* g, T* c) {
  const int S = S_;  // a plain int: GCC honours the unroll pragmas
  T acc[FkaCap<SI>::value];
  PF_UNROLL
  for (int s = 0; s < S; ++s) acc[s] = T(0);
  PF_UNROLL
  for (int j = 0; j < S; ++j) {
    const T gj = g[j];
    const T* col = fct + (S + j) * S;
    PF_UNROLL
    for (int s = 0; s < S; ++s) acc[s] += col[s] * gj;
  }
  PF_UNROLL
  for (int s = 0; s < S; ++s) c[s] = acc[s];
}

// Layers 2 and 3 of one entry: z = c + fc[:, :S] h; then out = relu(norm(z)) when norm != nullptr (layer 2),
// else out = relu(z) * w (layer 3, the alignment weights A).
//   fct [2S, S] (transposed), c [S] pool constant, h [S]; out z [S], out [S] (either may be nullptr)
template <typename T, typename SI>
PF_HOST_DEVICE inline void fka_layer_pool(SI S_, const T* fct, const T* c, const T* norm, T w, const T* h, T* z,
                                          T* out) {
  const int S = S_;  // a plain int: GCC honours the unroll pragmas
  T acc[FkaCap<SI>::value];
  PF_UNROLL
  for (int s = 0; s < S; ++s) acc[s] = c[s];
  PF_UNROLL
  for (int j = 0; j < S; ++j) {
    const T hj = h[j];
    const T* col = fct + j * S;
    PF_UNROLL
    for (int s = 0; s < S; ++s) acc[s] += col[s] * hj;
  }
  if (z != nullptr) {
    PF_UNROLL
    for (int s = 0; s < S; ++s) z[s] = acc[s];
  }
  if (out == nullptr) return;
  PF_UNROLL
  for (int s = 0; s < S; ++s) {
    out[s] = norm != nullptr ? fka_relu(fka_norm_pre(S, norm, s, acc[s])) : fka_relu(acc[s]) * w;
  }
}

// gin[j] += sum_s fc[s * ld + col0 + j] * g[s] for j < ncols: the input gradient of a 1x1 layer (or half of
// one), with fc in its own [S, ld] layout (unit stride over j).   fc [S, ld], g [S]; in/out gin [ncols]
template <typename T, typename SI, typename NI>
PF_HOST_DEVICE inline void fka_linear_t_acc(SI S_, NI ncols_, const T* fc, int ld, int col0, const T* g, T* gin) {
  const int S = S_, n = ncols_;  // plain ints: GCC honours the unroll pragmas
  T acc[FkaCap<SI>::value];  // ncols <= S
  PF_UNROLL
  for (int j = 0; j < n; ++j) acc[j] = gin[j];
  PF_UNROLL
  for (int s = 0; s < S; ++s) {
    const T gs = g[s];
    const T* row = fc + s * ld + col0;
    PF_UNROLL
    for (int j = 0; j < n; ++j) acc[j] += row[j] * gs;
  }
  PF_UNROLL
  for (int j = 0; j < n; ++j) gin[j] = acc[j];
}

// Gradient through relu(norm(z)): gp = gh where the pre-activation is > 0 (torch's relu rule), else 0.
//   norm [3, S], z [S], gh [S]; out gp [S] (may alias gh)
template <typename T, typename SI>
PF_HOST_DEVICE inline void fka_norm_relu_backward(SI S_, const T* norm, const T* z, const T* gh, T* gp) {
  const int S = S_;  // a plain int: GCC honours the unroll pragmas
  T out[FkaCap<SI>::value];
  PF_UNROLL_EW
  for (int s = 0; s < S; ++s) {
    const T g = gh[s];  // loaded unconditionally, so the select vectorises
    out[s] = fka_norm_pre(S, norm, s, z[s]) > T(0) ? g : T(0);
  }
  PF_UNROLL_EW
  for (int s = 0; s < S; ++s) gp[s] = out[s];
}

// The tensors and sizes of one fkaconv kernel call as both backends' kernels read them (the CUDA kernels take it by
// value; the CPU kernels' Job extends it); unused pointers are nullptr. fkaconv_args.h fills it from the call.
template <typename T>
struct FkaKernelArgs {
  const T* x = nullptr;          // [B, N, Cin]                 aggregate ops
  const T* u = nullptr;          // [B, M, K, 3]
  const T* w = nullptr;          // [B, M, K]
  const int64_t* idx = nullptr;  // [B, M, K], valid iff >= 0; x is read only for idx < N
  const T* fc1 = nullptr;        // [S, 3]                      backward ops
  const T* fc2 = nullptr;        // [S, 2S]                     backward ops
  const T* fc3 = nullptr;        // [S, 2S]                     aggregate backward
  const T* fc1t = nullptr;       // [3, S]   fc1 transposed
  const T* fc2t = nullptr;       // [2S, S]  fc2 transposed
  const T* fc3t = nullptr;       // [2S, S]  fc3 transposed     aggregate ops
  const T* norm1 = nullptr;      // [B, 3, S]
  const T* norm2 = nullptr;      // [B, 3, S]                   aggregate ops
  const T* grad_F = nullptr;     // [B, M, S, Cin]              aggregate backward
  const T* grad_mean = nullptr;  // [B, M, S]                   stats backward
  const T* grad_m2 = nullptr;    // [B, M, S]                   stats backward
  const T* mean = nullptr;       // [B, M, S] saved forward output, stats backward
  T* out_F = nullptr;            // [B, M, S, Cin]              aggregate forward
  T* out_mean = nullptr;         // [B, M, S]                   stats forward
  T* out_m2 = nullptr;           // [B, M, S]                   stats forward
  T* grad_u = nullptr;           // [B, M, K, 3]                backward ops
  T* grad_w = nullptr;           // [B, M, K]                   backward ops
  T* partial = nullptr;          // [B, blocks, P] parameter-gradient partials (FkaconvArgs::partials), backward ops
  T* align = nullptr;            // [B, M, K, S] alignment weights A, written by the aggregate backward
  int64_t B = 0, M = 0, K = 0, N = 0, Cin = 0;
};

// Layout of one row of parameter-gradient partials (P values): fc1 [S, 3] | fc2 [S, 2S] | fc3 [S, 2S] |
// norm1 [3, S] | norm2 [3, S]. Each kernel writes one such row per chunk of rows of one sample; the glue sums
// the chunks (deterministic, in ATen) and, for fc1-3, the samples.
struct FkaParamLayout { int64_t fc1, fc2, fc3, norm1, norm2, size; };

PF_HOST_DEVICE inline FkaParamLayout fka_param_layout(int64_t S) {
  FkaParamLayout l;
  l.fc1 = 0;
  l.fc2 = l.fc1 + 3 * S;
  l.fc3 = l.fc2 + 2 * S * S;
  l.norm1 = l.fc3 + 2 * S * S;
  l.norm2 = l.norm1 + 3 * S;
  l.size = l.norm2 + 3 * S;
  return l;
}

}  // namespace pointfusion
