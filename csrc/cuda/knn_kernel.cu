// CUDA kernels of pointfusion::knn. Only CUDA headers and csrc/include here (docs/build.md, rule 1); the torch glue
// is knn_cuda.cpp. Maths and the ordering rule are shared with the CPU kernel through knn_common.h.
#include <cuda_runtime.h>

#include <climits>
#include <cstdint>

#include "pointfusion/knn_common.h"
#include "pointfusion/knn_launch.h"

namespace pointfusion {
namespace cuda {
namespace {

constexpr int kThreads = 128;      // queries per block == points per shared-memory tile
constexpr int kQueue = 8;          // per-thread candidate queue in shared memory
constexpr int kUnroll = 4;         // points between two warp votes; the queue keeps room for kUnroll pushes
constexpr int64_t kMinChunk = 512; // fewest points a split chunk gets (smaller chunks only add merge work)
constexpr int64_t kMaxGenericD = 32;
constexpr int32_t kNone = INT32_MAX;

template <typename T> __device__ __forceinline__ T pf_inf();
template <> __device__ __forceinline__ float pf_inf<float>() { return __int_as_float(0x7f800000); }
template <> __device__ __forceinline__ double pf_inf<double>() { return __longlong_as_double(0x7ff0000000000000LL); }
template <typename T> __device__ __forceinline__ T pf_nan();
template <> __device__ __forceinline__ float pf_nan<float>() { return __int_as_float(0x7fffffff); }
template <> __device__ __forceinline__ double pf_nan<double>() { return __longlong_as_double(0x7fffffffffffffffLL); }

template <typename T> struct alignas(4 * sizeof(T)) Point4 { T x, y, z, pad; };  // one 16-byte load for float

__device__ __forceinline__ int64_t clamp_len(const int64_t* lengths, int64_t b, int64_t size) {
  if (lengths == nullptr) return size;
  const int64_t v = lengths[b];
  return v < 0 ? 0 : (v > size ? size : v);
}

// An empty register list: every slot the sentinel (+inf, kNone).
template <typename T, int KB>
__device__ __forceinline__ void clear_list(T (&dist)[KB], int32_t (&idx)[KB]) {
#pragma unroll
  for (int j = 0; j < KB; ++j) {
    dist[j] = pf_inf<T>();
    idx[j] = kNone;
  }
}

// Writes the first k entries of a sorted register list as the final answer (sentinel -> -1 / +inf).
template <typename T, int KB>
__device__ __forceinline__ void write_final(const T (&dist)[KB], const int32_t (&idx)[KB], int64_t k, T* out_dist,
                                            int64_t* out_idx) {
#pragma unroll
  for (int j = 0; j < KB; ++j) {
    if (j < k) {
      const bool none = idx[j] == kNone;
      out_dist[j] = none ? pf_inf<T>() : dist[j];
      out_idx[j] = none ? int64_t(-1) : int64_t(idx[j]);
    }
  }
}

// Layout: blockIdx.x = b * blocks_per_cloud + query block, blockIdx.y = chunk of the point range. Each thread
// owns one query and keeps its best KB candidates sorted in registers. The block walks its chunk of cloud b in
// tiles of kThreads points staged through shared memory (one coalesced load per tile, then broadcast reads).
// A candidate closer than the thread's current KB-th distance is pushed to the thread's queue in shared
// memory; when any lane of the warp is about to fill its queue, the whole warp merges its queues into the
// register lists at once. Insertion, the expensive part, then runs with most lanes busy instead of one lane
// at a time while the other 31 wait. With one chunk the result goes straight to out_*, else to the scratch
// lists that knn_merge_kernel combines.
template <typename T, int KB, bool kD3>
__global__ void __launch_bounds__(kThreads)
knn_kernel(const T* __restrict__ queries,          // [B, M, D]
           const T* __restrict__ points,           // [B, N, D]
           const int64_t* __restrict__ q_lengths,  // [B] or nullptr
           const int64_t* __restrict__ p_lengths,  // [B] or nullptr
           int64_t B, int64_t M, int64_t N, int64_t D, int64_t k, int64_t blocks_per_cloud, int64_t chunk,
           T* __restrict__ out_dist,               // [B, M, k]           (chunks == 1)
           int64_t* __restrict__ out_idx,          // [B, M, k]           (chunks == 1)
           T* __restrict__ scratch_dist,           // [chunks, B, M, k]   (chunks > 1)
           int32_t* __restrict__ scratch_idx) {    // [chunks, B, M, k]   (chunks > 1), kNone = empty
  extern __shared__ __align__(16) unsigned char smem[];
  T* queue_dist = reinterpret_cast<T*>(smem);                              // [kQueue][kThreads]
  int32_t* queue_idx = reinterpret_cast<int32_t*>(queue_dist + kQueue * kThreads);  // [kQueue][kThreads]
  unsigned char* tile_raw = reinterpret_cast<unsigned char*>(queue_idx + kQueue * kThreads);  // 16B aligned

  const int tid = threadIdx.x;
  const int64_t b = blockIdx.x / blocks_per_cloud;
  const int64_t m = (blockIdx.x % blocks_per_cloud) * kThreads + tid;
  const int64_t nq = clamp_len(q_lengths, b, M);
  const int64_t np = clamp_len(p_lengths, b, N);
  const int64_t begin = int64_t(blockIdx.y) * chunk;
  const int64_t end = min(np, begin + chunk);

  // Query coordinates and validity. Threads without a valid query still walk the tiles (they share the
  // barriers and warp votes) but queue nothing: their threshold is -inf.
  const T* q = queries + (b * M + (m < M ? m : 0)) * D;
  bool active = m < nq;
  T qx = T(0), qy = T(0), qz = T(0);
  if (active) {
    if (kD3) {
      qx = q[0];
      qy = q[1];
      qz = q[2];
      active = isfinite(qx) && isfinite(qy) && isfinite(qz);
    } else {
      for (int64_t d = 0; d < D; ++d) active = active && isfinite(q[d]);
    }
  }

  T best_dist[KB];
  int32_t best_idx[KB];
  clear_list(best_dist, best_idx);
  T threshold = active ? pf_inf<T>() : -pf_inf<T>();
  int count = 0;

  auto flush = [&]() {
    for (int c = 0; c < count; ++c)
      knn_insert_fixed<KB>(best_dist, best_idx, queue_dist[c * kThreads + tid], queue_idx[c * kThreads + tid]);
    count = 0;
    threshold = active ? best_dist[KB - 1] : -pf_inf<T>();
  };

  for (int64_t t0 = begin; t0 < end; t0 += kThreads) {
    const int tn = end - t0 < kThreads ? int(end - t0) : kThreads;
    __syncthreads();  // the previous tile has been consumed by every thread
    if (kD3) {
      Point4<T>* tile = reinterpret_cast<Point4<T>*>(tile_raw);
      if (tid < tn) {
        const T* p = points + (b * N + t0 + tid) * 3;
        const T x = p[0], y = p[1], z = p[2];
        const bool ok = isfinite(x) && isfinite(y) && isfinite(z);
        tile[tid] = Point4<T>{ok ? x : pf_nan<T>(), y, z, T(0)};  // NaN distance = never a neighbour
      }
    } else {
      T* tile = reinterpret_cast<T*>(tile_raw);
      for (int64_t e = tid; e < int64_t(tn) * D; e += kThreads) tile[e] = points[(b * N + t0) * D + e];
      __syncthreads();
      if (tid < tn) {
        bool ok = true;
        for (int64_t d = 0; d < D; ++d) ok = ok && isfinite(tile[tid * D + d]);
        if (!ok) tile[tid * D] = pf_nan<T>();
      }
    }
    __syncthreads();

    for (int j0 = 0; j0 < tn; j0 += kUnroll) {
#pragma unroll
      for (int u = 0; u < kUnroll; ++u) {
        const int j = j0 + u;
        if (j < tn) {
          T dist;
          if (kD3) {
            const Point4<T> p = reinterpret_cast<const Point4<T>*>(tile_raw)[j];
            const T dx = qx - p.x, dy = qy - p.y, dz = qz - p.z;
            dist = dx * dx + dy * dy + dz * dz;
          } else {
            dist = active ? knn_sq_dist(q, reinterpret_cast<const T*>(tile_raw) + int64_t(j) * D, D) : T(0);
          }
          if (dist < threshold) {
            queue_dist[count * kThreads + tid] = dist;
            queue_idx[count * kThreads + tid] = int32_t(t0 + j);
            ++count;
          }
        }
      }
      if (__any_sync(0xffffffffu, count > kQueue - kUnroll)) flush();
    }
  }
  flush();

  if (m >= M) return;
  if (gridDim.y == 1) {
    write_final<T, KB>(best_dist, best_idx, k, out_dist + (b * M + m) * k, out_idx + (b * M + m) * k);
  } else {
    const int64_t base = ((int64_t(blockIdx.y) * B + b) * M + m) * k;
#pragma unroll
    for (int j = 0; j < KB; ++j) {
      if (j < k) {
        scratch_dist[base + j] = best_dist[j];
        scratch_idx[base + j] = best_idx[j];
      }
    }
  }
}

// One thread per query: merges the chunks' sorted lists in chunk order (= increasing point index, which
// keeps the lower-index-first tie rule with a strict `<` insertion).
template <typename T, int KB>
__global__ void knn_merge_kernel(const T* __restrict__ scratch_dist,       // [chunks, B*M, k]
                                 const int32_t* __restrict__ scratch_idx,  // [chunks, B*M, k]
                                 int64_t BM, int64_t k, int64_t chunks,
                                 T* __restrict__ out_dist,                 // [B*M, k]
                                 int64_t* __restrict__ out_idx) {          // [B*M, k]
  const int64_t qi = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (qi >= BM) return;
  T best_dist[KB];
  int32_t best_idx[KB];
  clear_list(best_dist, best_idx);
  for (int64_t s = 0; s < chunks; ++s) {
    const int64_t base = (s * BM + qi) * k;
    for (int64_t j = 0; j < k; ++j) {
      const int32_t i = scratch_idx[base + j];
      if (i == kNone) break;
      knn_insert_fixed<KB>(best_dist, best_idx, scratch_dist[base + j], i);
    }
  }
  write_final<T, KB>(best_dist, best_idx, k, out_dist + qi * k, out_idx + qi * k);
}

// Any k and D, one thread per query, the sorted list kept directly in the output row (global memory).
// Correct but slow; used for k > 64 or D > kMaxGenericD.
template <typename T>
__global__ void knn_large_kernel(const T* __restrict__ queries, const T* __restrict__ points,
                                 const int64_t* __restrict__ q_lengths, const int64_t* __restrict__ p_lengths,
                                 int64_t B, int64_t M, int64_t N, int64_t D, int64_t k, T* __restrict__ out_dist,
                                 int64_t* __restrict__ out_idx) {
  const int64_t qi = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (qi >= B * M) return;
  const int64_t b = qi / M, m = qi % M;
  T* od = out_dist + qi * k;
  int64_t* oi = out_idx + qi * k;
  for (int64_t j = 0; j < k; ++j) {
    od[j] = pf_inf<T>();
    oi[j] = -1;
  }
  if (m >= clamp_len(q_lengths, b, M)) return;
  const T* q = queries + qi * D;
  for (int64_t d = 0; d < D; ++d)
    if (!isfinite(q[d])) return;
  const int64_t np = clamp_len(p_lengths, b, N);
  for (int64_t n = 0; n < np; ++n) {
    const T* p = points + (b * N + n) * D;
    bool ok = true;
    for (int64_t d = 0; d < D; ++d) ok = ok && isfinite(p[d]);
    if (ok) knn_insert(od, oi, k, knn_sq_dist(q, p, D), n);
  }
}

template <int KB> struct Bucket { static constexpr int value = KB; };

// Calls f(Bucket<KB>{}) with the smallest register-list length KB >= k; returns false if k > 64.
template <typename F> bool dispatch_bucket(int64_t k, F&& f) {
  if (k <= 1) f(Bucket<1>{});
  else if (k <= 8) f(Bucket<8>{});
  else if (k <= 16) f(Bucket<16>{});
  else if (k <= 32) f(Bucket<32>{});
  else if (k <= 64) f(Bucket<64>{});
  else return false;
  return true;
}

}  // namespace

int64_t knn_num_chunks(int64_t B, int64_t M, int64_t N, int64_t k, int num_sms) {
  if (k > 64 || B * M == 0) return 1;
  const int64_t threads = B * ((M + kThreads - 1) / kThreads) * kThreads;
  const int64_t target = int64_t(num_sms > 0 ? num_sms : 1) * 1024;  // about enough resident warps to fill the chip
  if (threads >= target) return 1;
  int64_t chunks = (target + threads - 1) / threads;
  const int64_t max_by_size = N / kMinChunk > 1 ? N / kMinChunk : 1;
  if (chunks > max_by_size) chunks = max_by_size;
  return chunks > 64 ? 64 : chunks;
}

template <typename T>
cudaError_t knn_launch(const T* queries, const T* points, const int64_t* queries_lengths, const int64_t* points_lengths,
                       int64_t B, int64_t M, int64_t N, int64_t D, int64_t k, int64_t chunks, T* out_dist,
                       int64_t* out_idx, T* scratch_dist, int32_t* scratch_idx, cudaStream_t stream) {
  if (B * M == 0) return cudaSuccess;
  const bool fast = k <= 64 && D <= kMaxGenericD;
  if (!fast || N >= int64_t(INT32_MAX)) {
    const int64_t blocks = (B * M + kThreads - 1) / kThreads;
    knn_large_kernel<T><<<dim3(unsigned(blocks)), kThreads, 0, stream>>>(
        queries, points, queries_lengths, points_lengths, B, M, N, D, k, out_dist, out_idx);
    return cudaGetLastError();
  }
  if (chunks < 1) chunks = 1;
  int64_t chunk = (N + chunks - 1) / chunks;
  chunk = (chunk + kThreads - 1) / kThreads * kThreads;
  const int64_t blocks_per_cloud = (M + kThreads - 1) / kThreads;
  const dim3 grid(unsigned(B * blocks_per_cloud), unsigned(chunks));
  const size_t queue_bytes = size_t(kQueue) * kThreads * (sizeof(T) + sizeof(int32_t));
  cudaError_t err = cudaSuccess;
  dispatch_bucket(k, [&](auto bucket) {
    constexpr int KB = decltype(bucket)::value;
    if (D == 3) {
      const size_t smem = queue_bytes + kThreads * sizeof(Point4<T>);
      knn_kernel<T, KB, true><<<grid, kThreads, smem, stream>>>(queries, points, queries_lengths, points_lengths, B, M,
                                                                N, D, k, blocks_per_cloud, chunk, out_dist, out_idx,
                                                                scratch_dist, scratch_idx);
    } else {
      const size_t smem = queue_bytes + size_t(kThreads) * D * sizeof(T);
      knn_kernel<T, KB, false><<<grid, kThreads, smem, stream>>>(queries, points, queries_lengths, points_lengths, B, M,
                                                                 N, D, k, blocks_per_cloud, chunk, out_dist, out_idx,
                                                                 scratch_dist, scratch_idx);
    }
    err = cudaGetLastError();
    if (err == cudaSuccess && chunks > 1) {
      const int64_t blocks = (B * M + kThreads - 1) / kThreads;
      knn_merge_kernel<T, KB>
          <<<unsigned(blocks), kThreads, 0, stream>>>(scratch_dist, scratch_idx, B * M, k, chunks, out_dist, out_idx);
      err = cudaGetLastError();
    }
  });
  return err;
}

template cudaError_t knn_launch<float>(const float*, const float*, const int64_t*, const int64_t*, int64_t, int64_t,
                                       int64_t, int64_t, int64_t, int64_t, float*, int64_t*, float*, int32_t*,
                                       cudaStream_t);
template cudaError_t knn_launch<double>(const double*, const double*, const int64_t*, const int64_t*, int64_t, int64_t,
                                        int64_t, int64_t, int64_t, int64_t, double*, int64_t*, double*, int32_t*,
                                        cudaStream_t);

}  // namespace cuda
}  // namespace pointfusion
