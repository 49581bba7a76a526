// CUDA kernels of pointfusion::scatter_to_image and pointfusion::gather_from_image (and their backward ops), and
// the pixel segments that the mean of pointfusion::sparse_depth reuses. Only CUDA headers (runtime, cub) and
// csrc/include here (docs/build.md, rule 1); the torch glue is scatter_cuda.cpp.
//
// Determinism: the forward scatters reduce each pixel's points in increasing index, read from a stable radix
// sort by pixel, so they match the CPU kernels bit for bit; the backward of scatter reads each point's pixel.
// Only gather's backward has a float-atomic path, and the glue swaps it for a sorted scatter when
// deterministic algorithms are on.
#include <cuda_runtime.h>
#include <cub/device/device_radix_sort.cuh>

#include <cstdint>

#include "pointfusion/scatter_common.h"
#include "pointfusion/scatter_launch.h"

namespace pointfusion {
namespace cuda {
namespace {

constexpr int kThreads = 256;
constexpr int64_t kMaxBlocks = 1 << 16;  // the kernels loop grid-stride past this
constexpr int64_t kChannelGroup = 8;     // channels one scatter thread handles for its pixel
constexpr size_t kAlign = 256;

unsigned num_blocks(int64_t work) {
  const int64_t blocks = (work + kThreads - 1) / kThreads;
  return unsigned(blocks < kMaxBlocks ? blocks : kMaxBlocks);
}

#define PF_GRID_STRIDE(i, total) \
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < (total); i += int64_t(gridDim.x) * blockDim.x)

// Accumulator type and conversions: float for float/__half/__nv_bfloat16, double for double.
template <typename T> struct Acc { using type = float; };
template <> struct Acc<double> { using type = double; };
__device__ __forceinline__ float to_acc(float x) { return x; }
__device__ __forceinline__ double to_acc(double x) { return x; }
__device__ __forceinline__ float to_acc(__half x) { return __half2float(x); }
__device__ __forceinline__ float to_acc(__nv_bfloat16 x) { return __bfloat162float(x); }
template <typename T> __device__ __forceinline__ T from_acc(typename Acc<T>::type x);
template <> __device__ __forceinline__ float from_acc<float>(float x) { return x; }
template <> __device__ __forceinline__ double from_acc<double>(double x) { return x; }
template <> __device__ __forceinline__ __half from_acc<__half>(float x) { return __float2half_rn(x); }
template <> __device__ __forceinline__ __nv_bfloat16 from_acc<__nv_bfloat16>(float x) { return __float2bfloat16_rn(x); }
template <typename A> __device__ __forceinline__ A neg_inf();
template <> __device__ __forceinline__ float neg_inf<float>() { return -__int_as_float(0x7f800000); }
template <> __device__ __forceinline__ double neg_inf<double>() { return -__longlong_as_double(0x7ff0000000000000LL); }

int end_bit_for(uint64_t max_key) {  // bits the radix sort must look at so that every key <= max_key sorts
  int bits = 1;
  while (bits < 32 && (uint64_t(1) << bits) <= max_key) ++bits;
  return bits;
}

size_t align_up(size_t bytes) { return (bytes + kAlign - 1) / kAlign * kAlign; }

// Sort key of every point: b * P + pixel, or B * P (sorts last) for a point without a pixel.
__global__ void segment_keys_kernel(const int64_t* __restrict__ pix, int64_t B, int64_t N, int64_t P,
                                    uint32_t* __restrict__ keys, int32_t* __restrict__ ids) {
  PF_GRID_STRIDE(i, B * N) {
    const int64_t p = checked_pix(pix[i], P);
    keys[i] = uint32_t(p < 0 ? B * P : (i / N) * P + p);
    ids[i] = int32_t(i);
  }
}

// After the sort, the first and one-past-last position of every key's run (begin/end start zeroed = empty).
__global__ void segment_bounds_kernel(const uint32_t* __restrict__ keys, int64_t BN, uint32_t sentinel,
                                      int32_t* __restrict__ begin, int32_t* __restrict__ end) {
  PF_GRID_STRIDE(i, BN) {
    const uint32_t k = keys[i];
    if (k == sentinel) continue;
    if (i == 0 || keys[i - 1] != k) begin[k] = int32_t(i);
    if (i + 1 == BN || keys[i + 1] != k) end[k] = int32_t(i + 1);
  }
}

__global__ void pixel_counts_kernel(const int64_t* __restrict__ pix, int64_t B, int64_t N, int64_t P,
                                    int32_t* __restrict__ counts) {
  PF_GRID_STRIDE(i, B * N) {
    const int64_t p = checked_pix(pix[i], P);
    if (p >= 0) atomicAdd(counts + (i / N) * P + p, 1);
  }
}

// One thread per (b, group of kChannelGroup channels, p), p fastest: the writes of one channel are coalesced
// across the warp, and the segment bounds are read once for the whole group.
template <typename T>
__global__ void scatter_kernel(const T* __restrict__ features,  // [B, C, N]
                               PixelSegments seg, int64_t B, int64_t C, int64_t N, int64_t P, Reduce reduce,
                               T* __restrict__ out) {           // [B, C, P]
  using A = typename Acc<T>::type;
  const int64_t G = (C + kChannelGroup - 1) / kChannelGroup;
  PF_GRID_STRIDE(i, B * G * P) {
    const int64_t p = i % P, g = (i / P) % G, b = i / (P * G);
    const int32_t lo = seg.begin[b * P + p], hi = seg.end[b * P + p];
    const int64_t c_end = (g + 1) * kChannelGroup < C ? (g + 1) * kChannelGroup : C;
    for (int64_t c = g * kChannelGroup; c < c_end; ++c) {
      const T* f = features + (b * C + c) * N;
      A acc = reduce == Reduce::Max ? neg_inf<A>() : A(0);
      for (int32_t j = lo; j < hi; ++j) {
        const A v = to_acc(f[seg.order[j] - b * N]);  // order holds flat ids b * N + n
        acc = reduce == Reduce::Max ? max_nan(acc, v) : acc + v;
      }
      const A r = hi == lo ? A(0) : (reduce == Reduce::Mean ? acc / A(hi - lo) : acc);
      out[(b * C + c) * P + p] = from_acc<T>(r);
    }
  }
}

// One thread per output element. Layout: n fastest (coalesced writes), or c fastest for channels-last images
// (coalesced reads of a pixel's channels).
template <typename T, bool kChannelsFastest>
__global__ void gather_kernel(const T* __restrict__ image, int64_t sB, int64_t sC, int64_t sP,
                              const int64_t* __restrict__ pix,    // [B, N]
                              const int32_t* __restrict__ counts,  // [B, P] or nullptr
                              int64_t B, int64_t C, int64_t N, int64_t P,
                              T* __restrict__ out) {              // [B, C, N]
  using A = typename Acc<T>::type;
  PF_GRID_STRIDE(i, B * C * N) {
    int64_t b, c, n;
    if (kChannelsFastest) {
      c = i % C;
      n = (i / C) % N;
      b = i / (C * N);
    } else {
      n = i % N;
      c = (i / N) % C;
      b = i / (C * N);
    }
    const int64_t p = checked_pix(pix[b * N + n], P);
    T r = from_acc<T>(A(0));
    if (p >= 0) {
      const T v = image[b * sB + c * sC + p * sP];
      r = counts == nullptr ? v : from_acc<T>(to_acc(v) / A(counts[b * P + p]));
    }
    out[(b * C + c) * N + n] = r;
  }
}

// Same thread layout as scatter_kernel. Per channel: count the pixel's points equal to its maximum, then give
// each of them grad / count. Every point belongs to one segment, so each output is written by one thread.
template <typename T>
__global__ void scatter_max_backward_kernel(const T* __restrict__ grad, int64_t sB, int64_t sC, int64_t sP,
                                            const T* __restrict__ features,  // [B, C, N]
                                            const T* __restrict__ out,       // [B, C, P]
                                            PixelSegments seg, int64_t B, int64_t C, int64_t N, int64_t P,
                                            T* __restrict__ grad_features) {  // [B, C, N], zeroed
  using A = typename Acc<T>::type;
  const int64_t G = (C + kChannelGroup - 1) / kChannelGroup;
  PF_GRID_STRIDE(i, B * G * P) {
    const int64_t p = i % P, g = (i / P) % G, b = i / (P * G);
    const int32_t lo = seg.begin[b * P + p], hi = seg.end[b * P + p];
    if (lo == hi) continue;
    const int64_t c_end = (g + 1) * kChannelGroup < C ? (g + 1) * kChannelGroup : C;
    for (int64_t c = g * kChannelGroup; c < c_end; ++c) {
      const int64_t row = (b * C + c) * N;
      const A m = to_acc(out[(b * C + c) * P + p]);
      int32_t ties = 0;
      for (int32_t j = lo; j < hi; ++j) ties += to_acc(features[row + (seg.order[j] - b * N)]) == m;
      if (ties == 0) continue;  // a NaN maximum: no point equals it
      const T share = from_acc<T>(to_acc(grad[b * sB + c * sC + p * sP]) / A(ties));
      for (int32_t j = lo; j < hi; ++j) {
        const int64_t k = row + (seg.order[j] - b * N);
        if (to_acc(features[k]) == m) grad_features[k] = share;
      }
    }
  }
}

// One thread per (b, c, n), n fastest: float atomics into the pixel's accumulator.
template <typename T, typename A>
__global__ void gather_backward_atomic_kernel(const T* __restrict__ grad_out,  // [B, C, N]
                                              const int64_t* __restrict__ pix, int64_t B, int64_t C, int64_t N,
                                              int64_t P, A* __restrict__ acc) {  // [B, C, P]
  PF_GRID_STRIDE(i, B * C * N) {
    const int64_t n = i % N, bc = i / N;
    const int64_t p = checked_pix(pix[(bc / C) * N + n], P);
    if (p >= 0) atomicAdd(acc + bc * P + p, A(to_acc(grad_out[i])));
  }
}

// Scratch layout of the segments: keys and ids before/after the sort, begin/end, cub's temp storage.
struct SegmentScratch {
  size_t keys_bytes, ids_bytes, bounds_bytes, temp_bytes;
  size_t total() const { return 2 * keys_bytes + 2 * ids_bytes + 2 * bounds_bytes + temp_bytes; }
};

cudaError_t segment_scratch(int64_t B, int64_t N, int64_t P, SegmentScratch* s) {
  const int64_t BN = B * N;
  s->keys_bytes = align_up(size_t(BN) * sizeof(uint32_t));
  s->ids_bytes = align_up(size_t(BN) * sizeof(int32_t));
  s->bounds_bytes = align_up(size_t(B * P) * sizeof(int32_t));
  size_t temp = 0;
  const cudaError_t err = cub::DeviceRadixSort::SortPairs(
      nullptr, temp, static_cast<const uint32_t*>(nullptr), static_cast<uint32_t*>(nullptr),
      static_cast<const int32_t*>(nullptr), static_cast<int32_t*>(nullptr), int(BN), 0, end_bit_for(uint64_t(B * P)));
  s->temp_bytes = align_up(temp);
  return err;
}

}  // namespace

size_t pixel_segments_scratch_bytes(int64_t B, int64_t N, int64_t P) {
  SegmentScratch s;
  if (segment_scratch(B, N, P, &s) != cudaSuccess) return 0;
  return s.total();
}

cudaError_t pixel_segments_build(const int64_t* pix, int64_t B, int64_t N, int64_t P, void* scratch,
                                 size_t scratch_bytes, PixelSegments* segments, cudaStream_t stream) {
  SegmentScratch s;
  cudaError_t err = segment_scratch(B, N, P, &s);
  if (err != cudaSuccess) return err;
  if (scratch_bytes < s.total()) return cudaErrorInvalidValue;
  const int64_t BN = B * N;
  char* base = static_cast<char*>(scratch);
  uint32_t* keys_in = reinterpret_cast<uint32_t*>(base);
  uint32_t* keys_out = reinterpret_cast<uint32_t*>(base + s.keys_bytes);
  int32_t* ids_in = reinterpret_cast<int32_t*>(base + 2 * s.keys_bytes);
  int32_t* ids_out = reinterpret_cast<int32_t*>(base + 2 * s.keys_bytes + s.ids_bytes);
  int32_t* begin = reinterpret_cast<int32_t*>(base + 2 * s.keys_bytes + 2 * s.ids_bytes);
  int32_t* end = reinterpret_cast<int32_t*>(base + 2 * s.keys_bytes + 2 * s.ids_bytes + s.bounds_bytes);
  void* temp = base + 2 * s.keys_bytes + 2 * s.ids_bytes + 2 * s.bounds_bytes;
  *segments = PixelSegments{ids_out, begin, end};

  err = cudaMemsetAsync(begin, 0, 2 * s.bounds_bytes, stream);  // begin and end are adjacent
  if (err != cudaSuccess || BN == 0) return err;
  segment_keys_kernel<<<num_blocks(BN), kThreads, 0, stream>>>(pix, B, N, P, keys_in, ids_in);
  if ((err = cudaGetLastError()) != cudaSuccess) return err;
  size_t temp_bytes = s.temp_bytes;
  err = cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys_in, keys_out, ids_in, ids_out, int(BN), 0,
                                        end_bit_for(uint64_t(B * P)), stream);
  if (err != cudaSuccess) return err;
  segment_bounds_kernel<<<num_blocks(BN), kThreads, 0, stream>>>(keys_out, BN, uint32_t(B * P), begin, end);
  return cudaGetLastError();
}

cudaError_t pixel_counts_launch(const int64_t* pix, int64_t B, int64_t N, int64_t P, int32_t* counts,
                                cudaStream_t stream) {
  cudaError_t err = cudaMemsetAsync(counts, 0, size_t(B * P) * sizeof(int32_t), stream);
  if (err != cudaSuccess || B * N == 0) return err;
  pixel_counts_kernel<<<num_blocks(B * N), kThreads, 0, stream>>>(pix, B, N, P, counts);
  return cudaGetLastError();
}

template <typename T>
cudaError_t scatter_launch(const T* features, const PixelSegments& segments, int64_t B, int64_t C, int64_t N, int64_t P,
                           Reduce reduce, T* out, cudaStream_t stream) {
  const int64_t work = B * ((C + kChannelGroup - 1) / kChannelGroup) * P;
  if (work == 0) return cudaSuccess;
  scatter_kernel<T><<<num_blocks(work), kThreads, 0, stream>>>(features, segments, B, C, N, P, reduce, out);
  return cudaGetLastError();
}

template <typename T>
cudaError_t gather_launch(const T* image, int64_t sB, int64_t sC, int64_t sP, bool channels_fastest, const int64_t* pix,
                          const int32_t* counts, int64_t B, int64_t C, int64_t N, int64_t P, T* out,
                          cudaStream_t stream) {
  const int64_t work = B * C * N;
  if (work == 0) return cudaSuccess;
  if (channels_fastest) {
    gather_kernel<T, true><<<num_blocks(work), kThreads, 0, stream>>>(image, sB, sC, sP, pix, counts, B, C, N, P, out);
  } else {
    gather_kernel<T, false><<<num_blocks(work), kThreads, 0, stream>>>(image, sB, sC, sP, pix, counts, B, C, N, P, out);
  }
  return cudaGetLastError();
}

template <typename T>
cudaError_t scatter_max_backward_launch(const T* grad, int64_t sB, int64_t sC, int64_t sP, const T* features,
                                        const T* out, const PixelSegments& segments, int64_t B, int64_t C, int64_t N,
                                        int64_t P, T* grad_features, cudaStream_t stream) {
  cudaError_t err = cudaMemsetAsync(grad_features, 0, size_t(B * C * N) * sizeof(T), stream);  // 0 bits = +0
  const int64_t work = B * ((C + kChannelGroup - 1) / kChannelGroup) * P;
  if (err != cudaSuccess || work == 0 || N == 0) return err;
  scatter_max_backward_kernel<T>
      <<<num_blocks(work), kThreads, 0, stream>>>(grad, sB, sC, sP, features, out, segments, B, C, N, P, grad_features);
  return cudaGetLastError();
}

template <typename T, typename A>
cudaError_t gather_backward_atomic_launch(const T* grad_out, const int64_t* pix, int64_t B, int64_t C, int64_t N,
                                          int64_t P, A* acc, cudaStream_t stream) {
  cudaError_t err = cudaMemsetAsync(acc, 0, size_t(B * C * P) * sizeof(A), stream);
  if (err != cudaSuccess || B * C * N == 0) return err;
  gather_backward_atomic_kernel<T, A><<<num_blocks(B * C * N), kThreads, 0, stream>>>(grad_out, pix, B, C, N, P, acc);
  return cudaGetLastError();
}

#define PF_INSTANTIATE(T)                                                                                            \
  template cudaError_t scatter_launch<T>(const T*, const PixelSegments&, int64_t, int64_t, int64_t, int64_t, Reduce, \
                                         T*, cudaStream_t);                                                          \
  template cudaError_t gather_launch<T>(const T*, int64_t, int64_t, int64_t, bool, const int64_t*, const int32_t*,   \
                                        int64_t, int64_t, int64_t, int64_t, T*, cudaStream_t);                       \
  template cudaError_t scatter_max_backward_launch<T>(const T*, int64_t, int64_t, int64_t, const T*, const T*,       \
                                                      const PixelSegments&, int64_t, int64_t, int64_t, int64_t, T*,  \
                                                      cudaStream_t);                                                 \
  template cudaError_t gather_backward_atomic_launch<T, typename Acc<T>::type>(                                      \
      const T*, const int64_t*, int64_t, int64_t, int64_t, int64_t, typename Acc<T>::type*, cudaStream_t);
PF_INSTANTIATE(float)
PF_INSTANTIATE(double)
PF_INSTANTIATE(__half)
PF_INSTANTIATE(__nv_bfloat16)
#undef PF_INSTANTIATE

}  // namespace cuda
}  // namespace pointfusion
