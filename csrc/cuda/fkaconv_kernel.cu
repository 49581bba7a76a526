// CUDA kernels of the fkaconv ops. Only CUDA headers and csrc/include here (docs/build.md, rule 1); the torch glue is
// fkaconv_cuda.cpp. The per-entry maths (layers, max-pool rule, norm backward) is fkaconv_common.h, shared with
// the CPU kernels, and every cross-entry sum runs in the CPU's order (entries in increasing k).
//
// Layout of the row kernels: grid (row blocks, B); a block owns rows_per_block consecutive support points of one
// sample, one warp per row at a time (rows warp, warp + warps, ...). The block's weights and its sample's norm
// blocks sit in shared memory; each warp has its own shared-memory row workspace: the row's entries (u, w, idx)
// and [K, S] tiles of per-entry intermediates. Per-entry phases run one lane per entry (k = lane, lane + 32, ...),
// per-channel phases one lane per kernel element s; __syncwarp() separates phases. The gathered features are
// never written: the aggregation streams x rows (one lane per channel) against the row's A tile. Backward
// kernels recompute the row's forward, accumulate the parameter gradients in lane-owned slots of a per-warp
// buffer, and write one row of partials per block (warps summed in a fixed order): no atomics anywhere.
#include <cuda_runtime.h>

#include <cstdint>

#include "pointfusion/fkaconv_common.h"
#include "pointfusion/fkaconv_launch.h"

namespace pointfusion {
namespace cuda {
namespace {

constexpr int S = int(kFkaS);
using SI = FixedInt<S>;
constexpr int kMaxWarps = 4;      // warps per block (fewer when K is large)
constexpr int kRowsPerWarp = 8;   // rows each warp handles per block (sets the partials' granularity)
constexpr int kStage = 32;        // channels staged per step of the grad-A product
constexpr int kStagePitch = 33;   // padded row pitch of the staged tiles (no bank conflicts)
constexpr int kTilesForward = 3;  // H1, Z2, A
constexpr int kTilesBackward = 6; // H1, Z2, Z3, TA, TB, TC
constexpr int64_t kP = 4 * kFkaS * kFkaS + 9 * kFkaS;  // fka_param_layout(S).size
constexpr int kWeights = 12 * S + 8 * S * S;           // fc1t fc2t fc3t fc1 fc2 fc3 norm1 norm2

PF_HOST_DEVICE constexpr size_t align16(size_t n) { return (n + 15) / 16 * 16; }

// Byte offsets of one warp's workspace (every segment 16-byte aligned).
struct WarpLayout { size_t idx, ent, gw, tiles, rowvec, am, stage, pacc, size; };

template <typename T>
PF_HOST_DEVICE inline WarpLayout warp_layout(int64_t K, bool backward, bool aggregate) {
  WarpLayout l;
  const size_t tiles = backward ? kTilesBackward : kTilesForward;
  l.idx = 0;
  l.ent = l.idx + align16(sizeof(int64_t) * K);
  l.gw = l.ent + align16(sizeof(T) * 4 * K);
  l.tiles = l.gw + align16(sizeof(T) * K);
  l.rowvec = l.tiles + align16(sizeof(T) * tiles * K * S);
  l.am = l.rowvec + align16(sizeof(T) * 6 * S);
  l.stage = l.am + align16(sizeof(int) * 2 * S);
  l.pacc = l.stage + ((backward && aggregate) ? align16(sizeof(T) * (K + S) * kStagePitch) : 0);
  l.size = l.pacc + (backward ? align16(sizeof(T) * kP) : 0);
  return l;
}

template <typename T>
size_t block_bytes(int64_t K, bool backward, bool aggregate, int warps) {
  return align16(sizeof(T) * kWeights) + size_t(warps) * warp_layout<T>(K, backward, aggregate).size;
}

// The shared-memory views of one warp's workspace and of the block's weights.
template <typename T>
struct Workspace {
  // block
  const T *fc1t, *fc2t, *fc3t, *fc1, *fc2, *fc3, *norm1, *norm2;
  // warp
  int64_t* idx;  // [K]
  T* ent;        // [K, 4]: u (0 where invalid), w (0 where invalid)
  T* gw;         // [K] grad w being accumulated
  T *H1, *Z2, *Z3, *TA, *TB, *TC;  // [K, S] tiles (forward kernels: H1, Z2 and TA = A)
  T *g1, *g2, *c2, *c3, *G, *gg;   // [S] row vectors: pools, pool constants, sum_k grad z, pool gradient
  int *am1, *am2;                  // [S] argmax entry of the pools
  T *XS, *GFS;                     // staging: [K, kStagePitch] features, [S, kStagePitch] grad_F
  T* pacc;                         // [kP] parameter-gradient accumulators of this warp
};

template <typename T>
__device__ Workspace<T> make_workspace(unsigned char* smem, int warp, int64_t K, bool backward, bool aggregate) {
  Workspace<T> ws;
  T* wts = reinterpret_cast<T*>(smem);
  ws.fc1t = wts;
  ws.fc2t = ws.fc1t + 3 * S;
  ws.fc3t = ws.fc2t + 2 * S * S;
  ws.fc1 = ws.fc3t + 2 * S * S;
  ws.fc2 = ws.fc1 + 3 * S;
  ws.fc3 = ws.fc2 + 2 * S * S;
  ws.norm1 = ws.fc3 + 2 * S * S;
  ws.norm2 = ws.norm1 + 3 * S;
  const WarpLayout l = warp_layout<T>(K, backward, aggregate);
  unsigned char* base = smem + align16(sizeof(T) * kWeights) + size_t(warp) * l.size;
  ws.idx = reinterpret_cast<int64_t*>(base + l.idx);
  ws.ent = reinterpret_cast<T*>(base + l.ent);
  ws.gw = reinterpret_cast<T*>(base + l.gw);
  T* tiles = reinterpret_cast<T*>(base + l.tiles);
  const int64_t tile = K * S;
  ws.H1 = tiles;
  ws.Z2 = tiles + tile;
  ws.TA = tiles + 2 * tile;
  ws.Z3 = backward ? tiles + 3 * tile : nullptr;
  ws.TB = backward ? tiles + 4 * tile : nullptr;
  ws.TC = backward ? tiles + 5 * tile : nullptr;
  T* rv = reinterpret_cast<T*>(base + l.rowvec);
  ws.g1 = rv;
  ws.g2 = rv + S;
  ws.c2 = rv + 2 * S;
  ws.c3 = rv + 3 * S;
  ws.G = rv + 4 * S;
  ws.gg = rv + 5 * S;
  ws.am1 = reinterpret_cast<int*>(base + l.am);
  ws.am2 = ws.am1 + S;
  ws.XS = reinterpret_cast<T*>(base + l.stage);
  ws.GFS = ws.XS + K * kStagePitch;
  ws.pacc = reinterpret_cast<T*>(base + l.pacc);
  return ws;
}

// Copies the block's weights (fc*t always, fc* when given) and sample b's norm blocks into shared memory.
template <typename T>
__device__ void load_weights(const FkaKernelArgs<T>& a, unsigned char* smem, int64_t b) {
  T* wts = reinterpret_cast<T*>(smem);
  const T* src[8] = {a.fc1t,
                     a.fc2t,
                     a.fc3t,
                     a.fc1,
                     a.fc2,
                     a.fc3,
                     a.norm1 ? a.norm1 + b * 3 * S : nullptr,
                     a.norm2 ? a.norm2 + b * 3 * S : nullptr};
  const int len[8] = {3 * S, 2 * S * S, 2 * S * S, 3 * S, 2 * S * S, 2 * S * S, 3 * S, 3 * S};
  int off = 0;
  for (int i = 0; i < 8; ++i) {
    for (int j = threadIdx.x; j < len[i]; j += blockDim.x) wts[off + j] = src[i] ? src[i][j] : T(0);
    off += len[i];
  }
}

__device__ __forceinline__ int warp_sum(int v) {
  for (int o = 16; o > 0; o >>= 1) v += __shfl_xor_sync(0xffffffffu, v, o);
  return v;
}

template <typename T>
__device__ __forceinline__ T h2_of(const Workspace<T>& ws, int64_t k, int s) {
  return fka_relu(fka_norm_pre(SI{}, ws.norm2, s, ws.Z2[k * S + s]));
}

// Loads row `row`'s entries into the workspace (invalid entries: u = 0, w = 0) and returns its number of
// valid entries (the same value on every lane).
template <typename T>
__device__ int load_row(const FkaKernelArgs<T>& a, const Workspace<T>& ws, int64_t row, int lane) {
  const int64_t K = a.K;
  int count = 0;
  for (int64_t k = lane; k < K; k += 32) {
    const int64_t e = row * K + k;
    const int64_t id = a.idx[e];
    const bool ok = id >= 0;
    count += ok;
    ws.idx[k] = id;
    #pragma unroll
    for (int d = 0; d < 3; ++d) ws.ent[4 * k + d] = ok ? a.u[3 * e + d] : T(0);
    ws.ent[4 * k + 3] = ok ? a.w[e] : T(0);
    ws.gw[k] = T(0);
  }
  __syncwarp();
  return warp_sum(count);
}

// g[s] = max_k h(k, s) * w_k and its first argmax, scanning k upwards with a strict > like the CPU (ties keep
// the lowest k), one lane per s.
template <typename T, typename H>
__device__ void pool_row(const Workspace<T>& ws, int64_t K, int lane, H h, T* g, int* am) {
  if (lane < S) {
    const int s = lane;
    T best = h(0, s) * ws.ent[3];
    int best_k = 0;
    for (int64_t k = 1; k < K; ++k) {
      const T v = h(k, s) * ws.ent[4 * k + 3];
      if (v > best) {
        best = v;
        best_k = int(k);
      }
    }
    g[s] = best;
    if (am != nullptr) am[s] = best_k;
  }
  __syncwarp();
}

// c[s] = sum_j fct[(S + j) * S + s] g[j] (one lane per s, the order of fka_pool_const).
template <typename T>
__device__ void pool_const_row(const T* fct, const T* g, T* c, int lane) {
  if (lane < S) {
    T acc = T(0);
    #pragma unroll
    for (int j = 0; j < S; ++j) acc += fct[(S + j) * S + lane] * g[j];
    c[lane] = acc;
  }
  __syncwarp();
}

// The forward of one row up to z2 (stats) or up to A (aggregate); tiles H1, Z2 (and, aggregate, A in `a_tile`
// and Z3 in `z3_tile` when given), pools g1/am1, c2 (and g2/am2, c3).
template <typename T>
__device__ void forward_row(const FkaKernelArgs<T>& a, const Workspace<T>& ws, int lane, bool aggregate, T* a_tile,
                            T* z3_tile, T* align_row) {
  const int64_t K = a.K;
  for (int64_t k = lane; k < K; k += 32) {
    T h1[S];
    fka_layer1(SI{}, ws.fc1t, ws.norm1, &ws.ent[4 * k], static_cast<T*>(nullptr), h1);
    #pragma unroll
    for (int s = 0; s < S; ++s) ws.H1[k * S + s] = h1[s];
  }
  __syncwarp();
  pool_row(ws, K, lane, [&](int64_t k, int s) { return ws.H1[k * S + s]; }, ws.g1, ws.am1);
  pool_const_row(ws.fc2t, ws.g1, ws.c2, lane);
  for (int64_t k = lane; k < K; k += 32) {
    T z2[S];
    fka_layer_pool(SI{}, ws.fc2t, ws.c2, static_cast<const T*>(nullptr), T(0), &ws.H1[k * S], z2,
                   static_cast<T*>(nullptr));
    #pragma unroll
    for (int s = 0; s < S; ++s) ws.Z2[k * S + s] = z2[s];
  }
  __syncwarp();
  if (!aggregate) return;
  pool_row(ws, K, lane, [&](int64_t k, int s) { return h2_of(ws, k, s); }, ws.g2, ws.am2);
  pool_const_row(ws.fc3t, ws.g2, ws.c3, lane);
  for (int64_t k = lane; k < K; k += 32) {
    T h2[S], z3[S], al[S];
    #pragma unroll
    for (int s = 0; s < S; ++s) h2[s] = h2_of(ws, k, s);
    fka_layer_pool(SI{}, ws.fc3t, ws.c3, static_cast<const T*>(nullptr), ws.ent[4 * k + 3], h2, z3, al);
    #pragma unroll
    for (int s = 0; s < S; ++s) {
      if (a_tile != nullptr) a_tile[k * S + s] = al[s];
      if (z3_tile != nullptr) z3_tile[k * S + s] = z3[s];
      if (align_row != nullptr) align_row[k * S + s] = al[s];
    }
  }
  __syncwarp();
}

// Forward kernels: the stats op (per-row mean and m2 of z2) and the aggregate op (F = X^T A).
template <typename T, bool kAggregate>
__global__ void fkaconv_forward_kernel(FkaKernelArgs<T> a, int rows_per_block) {
  extern __shared__ __align__(16) unsigned char smem[];
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32, warps = blockDim.x / 32;
  const int64_t b = blockIdx.y, K = a.K, M = a.M, Cin = a.Cin, N = a.N;
  load_weights(a, smem, b);
  __syncthreads();
  const Workspace<T> ws = make_workspace<T>(smem, warp, K, false, kAggregate);
  const int64_t m_end = min(M, int64_t(blockIdx.x + 1) * rows_per_block);
  for (int64_t m = int64_t(blockIdx.x) * rows_per_block + warp; m < m_end; m += warps) {
    const int64_t row = b * M + m;
    const int n_valid = load_row(a, ws, row, lane);
    if (kAggregate) {
      T* f = a.out_F + row * S * Cin;
      if (n_valid == 0) {
        for (int64_t i = lane; i < S * Cin; i += 32) f[i] = T(0);
        continue;
      }
      forward_row(a, ws, lane, true, ws.TA, static_cast<T*>(nullptr), static_cast<T*>(nullptr));
      // F[s, c] = sum_k A[k, s] x[idx_k, c]: one lane per channel, rows of x read coalesced.
      for (int64_t c0 = 0; c0 < Cin; c0 += 32) {
        const int64_t c = c0 + lane;
        T acc[S];
        #pragma unroll
        for (int s = 0; s < S; ++s) acc[s] = T(0);
        for (int64_t k = 0; k < K; ++k) {
          const int64_t id = ws.idx[k];
          if (id < 0) continue;
          const T xv = (c < Cin && id < N) ? a.x[(b * N + id) * Cin + c] : T(0);
          #pragma unroll
          for (int s = 0; s < S; ++s) acc[s] += ws.TA[k * S + s] * xv;
        }
        if (c < Cin) {
          #pragma unroll
          for (int s = 0; s < S; ++s) f[s * Cin + c] = acc[s];
        }
      }
    } else {
      T* mu = a.out_mean + row * S;
      T* sq = a.out_m2 + row * S;
      if (n_valid == 0) {
        if (lane < S) mu[lane] = sq[lane] = T(0);
        continue;
      }
      forward_row(a, ws, lane, false, static_cast<T*>(nullptr), static_cast<T*>(nullptr), static_cast<T*>(nullptr));
      if (lane < S) {
        const int s = lane;
        T sum = T(0);
        for (int64_t k = 0; k < K; ++k) {
          if (ws.idx[k] >= 0) sum += ws.Z2[k * S + s];
        }
        const T mean = sum / T(n_valid);
        T m2 = T(0);
        for (int64_t k = 0; k < K; ++k) {
          if (ws.idx[k] >= 0) {
            const T d = ws.Z2[k * S + s] - mean;
            m2 += d * d;
          }
        }
        mu[s] = mean;
        sq[s] = m2;
      }
    }
    __syncwarp();  // the workspace is reused by the next row
  }
}

// Weight gradient of a pooled layer into lane-owned slots: acc[s * 2S + j] += sum_k gz[k, s] h(k, j) (j < S) or
// G[s] g[j - S] (j >= S).
template <typename T, typename H>
__device__ void acc_pooled_layer(const Workspace<T>& ws, int64_t K, int lane, const T* gz, H h, const T* g, T* acc) {
  for (int p = lane; p < 2 * S * S; p += 32) {
    const int s = p / (2 * S), j = p % (2 * S);
    T v = T(0);
    if (j < S) {
      for (int64_t k = 0; k < K; ++k) v += gz[k * S + s] * h(k, j);
    } else {
      v = ws.G[s] * g[j - S];
    }
    acc[p] += v;
  }
}

// G[s] = sum_k gz[k, s] (one lane per s), then gg[j] = sum_s fc[s, S + j] G[s] (one lane per j).
template <typename T>
__device__ void pool_gradient(const Workspace<T>& ws, int64_t K, int lane, const T* gz, const T* fc) {
  if (lane < S) {
    T v = T(0);
    for (int64_t k = 0; k < K; ++k) v += gz[k * S + lane];
    ws.G[lane] = v;
  }
  __syncwarp();
  if (lane < S) {
    T v = T(0);
    #pragma unroll
    for (int s = 0; s < S; ++s) v += fc[s * 2 * S + S + lane] * ws.G[s];
    ws.gg[lane] = v;
  }
  __syncwarp();
}

// The input gradient of entry k of a pooled layer from its pre-activation gradient gz = TA: gh[j] = sum_s
// fc[s, j] gz[k, s] (fc's first S columns), plus the pool gradient gg[j] * w_k for every channel j whose max-pool
// picked k (am[j] == k). Returns grad w_k: gw[k] plus gg[j] * h(k, j) over those channels.
template <typename T, typename H>
__device__ __forceinline__ T pooled_input_grad(const Workspace<T>& ws, const T* fc, const int* am, int64_t k, H h,
                                               T (&gh)[S]) {
  #pragma unroll
  for (int s = 0; s < S; ++s) gh[s] = T(0);
  fka_linear_t_acc(SI{}, SI{}, fc, 2 * S, 0, &ws.TA[k * S], gh);
  const T wk = ws.ent[4 * k + 3];
  T gwk = ws.gw[k];
  #pragma unroll
  for (int j = 0; j < S; ++j) {
    if (am[j] == k) {
      gh[j] += ws.gg[j] * wk;
      gwk += ws.gg[j] * h(k, j);
    }
  }
  return gwk;
}

// Norm gradients of one row from TB (grad of the pre-activation) and the pre-norm values z(k, s): lanes s < S.
template <typename T, typename Z>
__device__ void acc_norm(const Workspace<T>& ws, int64_t K, int lane, const T* norm, Z z, T* acc) {
  if (lane < S) {
    const int s = lane;
    T g_mean = T(0), g_scale = T(0), g_shift = T(0);
    for (int64_t k = 0; k < K; ++k) {
      const T gp = ws.TB[k * S + s];
      g_mean -= gp * norm[S + s];
      g_scale += gp * (z(k, s) - norm[s]);
      g_shift += gp;
    }
    acc[s] += g_mean;
    acc[S + s] += g_scale;
    acc[2 * S + s] += g_shift;
  }
}

// Backward kernels of the stats op and of the aggregate op.
template <typename T, bool kAggregate>
__global__ void fkaconv_backward_kernel(FkaKernelArgs<T> a, int rows_per_block) {
  extern __shared__ __align__(16) unsigned char smem[];
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32, warps = blockDim.x / 32;
  const int64_t b = blockIdx.y, K = a.K, M = a.M, Cin = a.Cin, N = a.N;
  const FkaParamLayout L = fka_param_layout(S);
  load_weights(a, smem, b);
  const Workspace<T> ws = make_workspace<T>(smem, warp, K, true, kAggregate);
  for (int p = lane; p < kP; p += 32) ws.pacc[p] = T(0);
  __syncthreads();
  const T* n1 = ws.norm1;
  const T* n2 = ws.norm2;

  const int64_t m_end = min(M, int64_t(blockIdx.x + 1) * rows_per_block);
  for (int64_t m = int64_t(blockIdx.x) * rows_per_block + warp; m < m_end; m += warps) {
    const int64_t row = b * M + m;
    const int n_valid = load_row(a, ws, row, lane);
    if (n_valid == 0) {
      for (int64_t i = lane; i < K * 3; i += 32) a.grad_u[row * K * 3 + i] = T(0);
      for (int64_t i = lane; i < K; i += 32) a.grad_w[row * K + i] = T(0);
      continue;
    }
    forward_row(a, ws, lane, kAggregate, static_cast<T*>(nullptr), ws.Z3,
                kAggregate ? a.align + row * K * S : static_cast<T*>(nullptr));

    if (kAggregate) {
      // grad A = grad_F x_gathered^T, [K, S], 32 channels at a time through shared memory.
      for (int64_t i = lane; i < K * S; i += 32) ws.TA[i] = T(0);
      __syncwarp();
      const T* gf = a.grad_F + row * S * Cin;
      for (int64_t c0 = 0; c0 < Cin; c0 += kStage) {
        const int64_t c = c0 + lane;
        #pragma unroll
        for (int s = 0; s < S; ++s) ws.GFS[s * kStagePitch + lane] = c < Cin ? gf[s * Cin + c] : T(0);
        for (int64_t k = 0; k < K; ++k) {
          const int64_t id = ws.idx[k];
          ws.XS[k * kStagePitch + lane] = (c < Cin && id >= 0 && id < N) ? a.x[(b * N + id) * Cin + c] : T(0);
        }
        __syncwarp();
        for (int64_t p = lane; p < K * S; p += 32) {
          const int64_t k = p / S;
          const int s = int(p % S);
          T v = T(0);
          for (int cc = 0; cc < kStage; ++cc) v += ws.XS[k * kStagePitch + cc] * ws.GFS[s * kStagePitch + cc];
          ws.TA[p] += v;
        }
        __syncwarp();
      }
      // Through A = relu(z3) * w: TA <- grad z3, gw <- sum_s grad A relu(z3).
      for (int64_t k = lane; k < K; k += 32) {
        const T wk = ws.ent[4 * k + 3];
        T gwk = T(0);
        #pragma unroll
        for (int s = 0; s < S; ++s) {
          const T ga = ws.TA[k * S + s], z = ws.Z3[k * S + s];
          gwk += ga * fka_relu(z);
          ws.TA[k * S + s] = z > T(0) ? ga * wk : T(0);
        }
        ws.gw[k] = gwk;
      }
      __syncwarp();
      // Layer 3 (pooled on layer 2): weight gradient, pool gradient gg, then grad h2 and through norm 2.
      const auto h2_at = [&](int64_t k, int j) { return h2_of(ws, k, j); };
      pool_gradient(ws, K, lane, ws.TA, ws.fc3);
      acc_pooled_layer(ws, K, lane, ws.TA, h2_at, ws.g2, ws.pacc + L.fc3);
      for (int64_t k = lane; k < K; k += 32) {
        T gh2[S], z2[S];
        ws.gw[k] = pooled_input_grad(ws, ws.fc3, ws.am2, k, h2_at, gh2);
        #pragma unroll
        for (int s = 0; s < S; ++s) z2[s] = ws.Z2[k * S + s];
        fka_norm_relu_backward(SI{}, n2, z2, gh2, &ws.TB[k * S]);
      }
      __syncwarp();
      acc_norm(ws, K, lane, n2, [&](int64_t k, int s) { return ws.Z2[k * S + s]; }, ws.pacc + L.norm2);
      for (int64_t p = lane; p < K * S; p += 32) ws.TA[p] = ws.TB[p] * n2[S + int(p % S)];  // grad z2
      __syncwarp();
    } else {
      // Stats: mean = sum z2 / n and m2 = sum (z2 - mean)^2 over the valid entries; sum (z2 - mean) = 0.
      const T* gm = a.grad_mean + row * S;
      const T* gs = a.grad_m2 + row * S;
      const T* mu = a.mean + row * S;
      for (int64_t p = lane; p < K * S; p += 32) {
        const int64_t k = p / S;
        const int s = int(p % S);
        ws.TA[p] = ws.idx[k] >= 0 ? gm[s] / T(n_valid) + T(2) * gs[s] * (ws.Z2[p] - mu[s]) : T(0);
      }
      __syncwarp();
    }

    // Layer 2 (pooled on layer 1) from TA = grad z2, then layer 1.
    const auto h1_at = [&](int64_t k, int j) { return ws.H1[k * S + j]; };
    pool_gradient(ws, K, lane, ws.TA, ws.fc2);
    acc_pooled_layer(ws, K, lane, ws.TA, h1_at, ws.g1, ws.pacc + L.fc2);
    for (int64_t k = lane; k < K; k += 32) {
      T gh1[S], z1[S], h1[S], gz1[S];
      const T gwk = pooled_input_grad(ws, ws.fc2, ws.am1, k, h1_at, gh1);
      fka_layer1(SI{}, ws.fc1t, n1, &ws.ent[4 * k], z1, h1);
      fka_norm_relu_backward(SI{}, n1, z1, gh1, &ws.TB[k * S]);
      #pragma unroll
      for (int s = 0; s < S; ++s) {
        ws.TC[k * S + s] = z1[s];
        gz1[s] = ws.TB[k * S + s] * n1[S + s];
      }
      T gu[3] = {T(0), T(0), T(0)};
      fka_linear_t_acc(SI{}, FixedInt<3>{}, ws.fc1, 3, 0, gz1, gu);
      const bool ok = ws.idx[k] >= 0;
      #pragma unroll
      for (int d = 0; d < 3; ++d) a.grad_u[(row * K + k) * 3 + d] = ok ? gu[d] : T(0);
      a.grad_w[row * K + k] = ok ? gwk : T(0);
    }
    __syncwarp();
    acc_norm(ws, K, lane, n1, [&](int64_t k, int s) { return ws.TC[k * S + s]; }, ws.pacc + L.norm1);
    for (int p = lane; p < 3 * S; p += 32) {
      const int s = p / 3, d = p % 3;
      T v = T(0);
      for (int64_t k = 0; k < K; ++k) v += ws.TB[k * S + s] * n1[S + s] * ws.ent[4 * k + d];
      ws.pacc[L.fc1 + p] += v;
    }
    __syncwarp();  // the workspace is reused by the next row
  }

  // One row of partials per block: the warps' accumulators summed in warp order.
  __syncthreads();
  T* out = a.partial + (b * int64_t(gridDim.x) + blockIdx.x) * kP;
  for (int p = threadIdx.x; p < kP; p += blockDim.x) {
    T v = T(0);
    for (int w = 0; w < warps; ++w) v += make_workspace<T>(smem, w, K, true, kAggregate).pacc[p];
    out[p] = v;
  }
}

// One warp per point p = b * N + n, one lane per channel: the sum over the point's incoming entries in order.
template <typename T>
__global__ void fkaconv_grad_x_kernel(const T* __restrict__ align, const T* __restrict__ grad_F,
                                      const int64_t* __restrict__ order, const int64_t* __restrict__ offsets,
                                      int64_t BN, int64_t K, int64_t Cin, T* __restrict__ grad_x) {
  const int64_t p = (int64_t(blockIdx.x) * blockDim.x + threadIdx.x) / 32;
  const int lane = threadIdx.x % 32;
  if (p >= BN) return;
  const int64_t begin = offsets[p], end = offsets[p + 1];
  for (int64_t c0 = 0; c0 < Cin; c0 += 32) {
    const int64_t c = c0 + lane;
    T acc = T(0);
    if (c < Cin) {
      for (int64_t t = begin; t < end; ++t) {
        const int64_t e = order[t];
        const T* al = align + e * S;
        const T* g = grad_F + (e / K) * S * Cin + c;
        #pragma unroll
        for (int s = 0; s < S; ++s) acc += al[s] * g[s * Cin];
      }
      grad_x[p * Cin + c] = acc;
    }
  }
}

// Warps per block for this K: the most (<= kMaxWarps) whose shared memory fits max_smem_bytes; 0 if none.
template <typename T>
int warps_for(int64_t K, bool backward, bool aggregate, int64_t max_smem_bytes) {
  for (int w = kMaxWarps; w >= 1; --w) {
    if (int64_t(block_bytes<T>(K, backward, aggregate, w)) <= max_smem_bytes) return w;
  }
  return 0;
}

template <typename T, typename Kernel>
cudaError_t launch_rows(Kernel kernel, const FkaKernelArgs<T>& a, bool backward, bool aggregate, int64_t rows_per_block,
                        int64_t max_smem_bytes, cudaStream_t stream) {
  if (a.B * a.M == 0 || a.K == 0) return cudaSuccess;
  const int warps = int(rows_per_block / kRowsPerWarp);
  if (warps < 1 || warps > kMaxWarps || rows_per_block != int64_t(warps) * kRowsPerWarp || a.B > 65535) {
    return cudaErrorInvalidConfiguration;
  }
  const size_t smem = block_bytes<T>(a.K, backward, aggregate, warps);
  if (int64_t(smem) > max_smem_bytes) return cudaErrorInvalidValue;
  if (smem > 48 * 1024) {
    const cudaError_t err = cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize, int(smem));
    if (err != cudaSuccess) return err;
  }
  const dim3 grid(unsigned((a.M + rows_per_block - 1) / rows_per_block), unsigned(a.B));
  kernel<<<grid, warps * 32, smem, stream>>>(a, int(rows_per_block));
  return cudaGetLastError();
}

}  // namespace

template <typename T>
int64_t fkaconv_rows_per_block(int64_t K, bool backward, bool aggregate, int64_t max_smem_bytes) {
  return int64_t(warps_for<T>(K, backward, aggregate, max_smem_bytes)) * kRowsPerWarp;
}

template <typename T>
cudaError_t fkaconv_forward_launch(const FkaKernelArgs<T>& a, bool aggregate, int64_t rows_per_block,
                                   int64_t max_smem_bytes, cudaStream_t stream) {
  const auto kernel = aggregate ? fkaconv_forward_kernel<T, true> : fkaconv_forward_kernel<T, false>;
  return launch_rows(kernel, a, false, aggregate, rows_per_block, max_smem_bytes, stream);
}

template <typename T>
cudaError_t fkaconv_backward_launch(const FkaKernelArgs<T>& a, bool aggregate, int64_t rows_per_block,
                                    int64_t max_smem_bytes, cudaStream_t stream) {
  const auto kernel = aggregate ? fkaconv_backward_kernel<T, true> : fkaconv_backward_kernel<T, false>;
  return launch_rows(kernel, a, true, aggregate, rows_per_block, max_smem_bytes, stream);
}

template <typename T>
cudaError_t fkaconv_grad_x_launch(const T* align, const T* grad_F, const int64_t* order, const int64_t* offsets,
                                  int64_t BN, int64_t K, int64_t Cin, T* grad_x, cudaStream_t stream) {
  if (BN == 0 || Cin == 0) return cudaSuccess;
  constexpr int kThreads = 128;
  const int64_t blocks = (BN * 32 + kThreads - 1) / kThreads;
  fkaconv_grad_x_kernel<T>
      <<<unsigned(blocks), kThreads, 0, stream>>>(align, grad_F, order, offsets, BN, K, Cin, grad_x);
  return cudaGetLastError();
}

#define PF_INSTANTIATE(T)                                                                                             \
  template int64_t fkaconv_rows_per_block<T>(int64_t, bool, bool, int64_t);                                           \
  template cudaError_t fkaconv_forward_launch<T>(const FkaKernelArgs<T>&, bool, int64_t, int64_t, cudaStream_t);      \
  template cudaError_t fkaconv_backward_launch<T>(const FkaKernelArgs<T>&, bool, int64_t, int64_t, cudaStream_t);     \
  template cudaError_t fkaconv_grad_x_launch<T>(const T*, const T*, const int64_t*, const int64_t*, int64_t, int64_t, \
                                                int64_t, T*, cudaStream_t);
PF_INSTANTIATE(float)
PF_INSTANTIATE(double)
#undef PF_INSTANTIATE

}  // namespace cuda
}  // namespace pointfusion
