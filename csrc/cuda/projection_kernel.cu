// CUDA kernels of pointfusion::project_points and the z-buffer of pointfusion::sparse_depth. Only CUDA headers and
// csrc/include here (docs/build.md, rule 1); the torch glue is projection_cuda.cpp. The maths and the pixel rule are
// shared with the CPU kernels through projection_common.h.
#include <cuda_runtime.h>

#include <cstdint>

#include "pointfusion/projection_common.h"
#include "pointfusion/projection_launch.h"
#include "pointfusion/scatter_common.h"

namespace pointfusion {
namespace cuda {
namespace {

constexpr int kThreads = 256;

unsigned num_blocks(int64_t work) { return grid_stride_blocks(work, kThreads); }

// Bit patterns of positive floats order like the floats, so an unsigned atomicMin on them is a float min.
template <typename T> struct DepthBits;
template <> struct DepthBits<float> {
  using type = unsigned int;
  static __device__ type of(float x) { return __float_as_uint(x); }
  static __device__ float value(type b) { return __uint_as_float(b); }
};
template <> struct DepthBits<double> {
  using type = unsigned long long;
  static __device__ type of(double x) { return static_cast<type>(__double_as_longlong(x)); }
  static __device__ double value(type b) { return __longlong_as_double(static_cast<long long>(b)); }
};

// One thread per point (grid-stride over B * N): independent, coalesced reads and writes.
template <typename T>
__global__ void project_points_kernel(const T* __restrict__ points,       // [B, N, 3]
                                      const T* __restrict__ intrinsics,   // [B or 1, 3, 3]
                                      int64_t k_stride,
                                      const T* __restrict__ extrinsics,   // [B or 1, 4, 4] or nullptr
                                      int64_t e_stride,
                                      const int64_t* __restrict__ lengths,  // [B] or nullptr
                                      int64_t B, int64_t N, int64_t H, int64_t W,
                                      int64_t* __restrict__ pix,          // [B, N]
                                      T* __restrict__ uv,                 // [B, N, 2]
                                      T* __restrict__ depth) {            // [B, N]
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < B * N; i += int64_t(gridDim.x) * blockDim.x) {
    const int64_t b = i / N, n = i - b * N;
    project_one(points + i * 3, lengths == nullptr || n < lengths[b], intrinsics + b * k_stride,
                extrinsics == nullptr ? nullptr : extrinsics + b * e_stride, H, W, pix + i, uv + 2 * i, depth + i);
  }
}

// Pass 1 of the z-buffer, one thread per point: atomicMin of the depth bits into the pixel's slot (which starts
// as all ones, above the bits of every positive float). Integer atomics: the result does not depend on order.
template <typename T>
__global__ void zbuffer_points_kernel(const int64_t* __restrict__ pix,   // [B, N]
                                      const T* __restrict__ depth,       // [B, N]
                                      int64_t B, int64_t N, int64_t P,
                                      typename DepthBits<T>::type* bits) {  // [B, P]
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < B * N; i += int64_t(gridDim.x) * blockDim.x) {
    const int64_t p = checked_pix(pix[i], P);
    const T d = depth[i];
    if (p >= 0 && depth_ok(d)) atomicMin(bits + (i / N) * P + p, DepthBits<T>::of(d));
  }
}

// Pass 2, one thread per pixel: bits -> depth in place (0 and mask false where no point landed).
template <typename T>
__global__ void zbuffer_resolve_kernel(int64_t BP, T* __restrict__ depth_map,  // [B, P], holding bits on entry
                                       bool* __restrict__ mask) {              // [B, P]
  using Bits = typename DepthBits<T>::type;
  for (int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x; i < BP; i += int64_t(gridDim.x) * blockDim.x) {
    const Bits b = reinterpret_cast<const Bits*>(depth_map)[i];
    const bool hit = b != ~Bits(0);
    mask[i] = hit;
    depth_map[i] = hit ? DepthBits<T>::value(b) : T(0);
  }
}

}  // namespace

template <typename T>
cudaError_t project_points_launch(const T* points, const T* intrinsics, int64_t k_stride, const T* extrinsics,
                                  int64_t e_stride, const int64_t* lengths, int64_t B, int64_t N, int64_t H, int64_t W,
                                  int64_t* pix, T* uv, T* depth, cudaStream_t stream) {
  if (B * N == 0) return cudaSuccess;
  project_points_kernel<T><<<num_blocks(B * N), kThreads, 0, stream>>>(points, intrinsics, k_stride, extrinsics,
                                                                       e_stride, lengths, B, N, H, W, pix, uv, depth);
  return cudaGetLastError();
}

template <typename T>
cudaError_t sparse_depth_min_launch(const int64_t* pix, const T* depth, int64_t B, int64_t N, int64_t P, T* depth_map,
                                    bool* mask, cudaStream_t stream) {
  using Bits = typename DepthBits<T>::type;
  static_assert(sizeof(Bits) == sizeof(T), "depth bits must alias the depth map");
  if (B * P == 0) return cudaSuccess;
  cudaError_t err = cudaMemsetAsync(depth_map, 0xFF, size_t(B * P) * sizeof(T), stream);
  if (err != cudaSuccess) return err;
  if (B * N > 0) {
    zbuffer_points_kernel<T>
        <<<num_blocks(B * N), kThreads, 0, stream>>>(pix, depth, B, N, P, reinterpret_cast<Bits*>(depth_map));
    err = cudaGetLastError();
    if (err != cudaSuccess) return err;
  }
  zbuffer_resolve_kernel<T><<<num_blocks(B * P), kThreads, 0, stream>>>(B * P, depth_map, mask);
  return cudaGetLastError();
}

template cudaError_t project_points_launch<float>(const float*, const float*, int64_t, const float*, int64_t,
                                                  const int64_t*, int64_t, int64_t, int64_t, int64_t, int64_t*, float*,
                                                  float*, cudaStream_t);
template cudaError_t project_points_launch<double>(const double*, const double*, int64_t, const double*, int64_t,
                                                   const int64_t*, int64_t, int64_t, int64_t, int64_t, int64_t*,
                                                   double*, double*, cudaStream_t);
template cudaError_t sparse_depth_min_launch<float>(const int64_t*, const float*, int64_t, int64_t, int64_t, float*,
                                                    bool*, cudaStream_t);
template cudaError_t sparse_depth_min_launch<double>(const int64_t*, const double*, int64_t, int64_t, int64_t, double*,
                                                     bool*, cudaStream_t);

}  // namespace cuda
}  // namespace pointfusion
