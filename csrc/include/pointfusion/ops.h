// Declarations of pointfusion's backend functions. The schemas (the public contract, what torch.ops sees) are in
// csrc/pointfusion.cpp; the Python wrappers with defaults and docs are in pointfusion/ops/.
#pragma once

#include <ATen/core/Tensor.h>

#include <tuple>

#include "pointfusion/scatter_common.h"

namespace pointfusion {

// ---- knn -------------------------------------------------------------------------------------------------------
// Exact k nearest neighbours of each query among the points of the same cloud.
// Args:
//   queries          [B, M, D] float16/bfloat16/float32/float64
//   points           [B, N, D] same dtype and device
//   queries_lengths  optional int64 [B]: valid queries per cloud (default M); rows past it get -1 / +inf
//   points_lengths   optional int64 [B]: valid points per cloud (default N)
//   k                > 0; may exceed the number of valid points (the rest is -1 / +inf)
// Returns (dist, idx):
//   dist  [B, M, k] dtype of the inputs: squared Euclidean distances, ascending, +inf where idx == -1
//   idx   [B, M, k] int64: indices into the cloud's N points, ties broken by the lower index, -1 = none
// Points and queries with a non-finite coordinate are invalid: never neighbours; invalid queries get -1 / +inf.
// float16/bfloat16 inputs are computed in float32 and the distances rounded to the input dtype at the end.
void check_knn_inputs(const at::Tensor& queries, const at::Tensor& points,
                      const c10::optional<at::Tensor>& queries_lengths, const c10::optional<at::Tensor>& points_lengths,
                      int64_t k);

std::tuple<at::Tensor, at::Tensor> knn_cpu(const at::Tensor& queries, const at::Tensor& points,
                                           const c10::optional<at::Tensor>& queries_lengths,
                                           const c10::optional<at::Tensor>& points_lengths, int64_t k);

#ifdef PF_WITH_CUDA
std::tuple<at::Tensor, at::Tensor> knn_cuda(const at::Tensor& queries, const at::Tensor& points,
                                            const c10::optional<at::Tensor>& queries_lengths,
                                            const c10::optional<at::Tensor>& points_lengths, int64_t k);
#endif

// ---- project_points ----------------------------------------------------------------------------------------------
// Pinhole projection of padded point clouds into an H x W grid (convention in projection_common.h).
// Args:
//   points      [B, N, 3] float32/float64: camera frame (x right, y down, z forward), or world frame with extrinsics
//   intrinsics  [B, 3, 3] or [3, 3], dtype and device of points: K of the target H x W grid; finite, invertible
//   extrinsics  optional [B, 4, 4] or [4, 4], dtype of points: world -> camera (the last row is not used); finite
//   lengths     optional int64 [B]: valid points per cloud (default N)
//   height, width  > 0: the grid
// Returns (uv, depth, pix) (float outputs first; pointfusion.ops.project_points returns them as (pix, uv, depth)):
//   uv     [B, N, 2] dtype of points: the projection (u, v) of every valid point, also outside the grid or behind
//          the camera; 0 for padding and non-finite points
//   depth  [B, N] dtype of points: camera-frame z of every valid point; 0 for padding and non-finite points
//   pix    [B, N] int64 flat pixel index v * W + u, -1 for padding, non-finite points, z <= 0 or outside the grid
void check_project_points_inputs(const at::Tensor& points, const at::Tensor& intrinsics,
                                 const c10::optional<at::Tensor>& extrinsics, const c10::optional<at::Tensor>& lengths,
                                 int64_t height, int64_t width);
// Value checks that read the tensors (finite, invertible intrinsics; finite extrinsics; lengths in [0, N]):
// always on the CPU; for CUDA tensors the Python wrapper runs them when validation is on.
void check_project_points_values_cpu(const at::Tensor& points, const at::Tensor& intrinsics,
                                     const c10::optional<at::Tensor>& extrinsics,
                                     const c10::optional<at::Tensor>& lengths);

std::tuple<at::Tensor, at::Tensor, at::Tensor> project_points_cpu(const at::Tensor& points,
                                                                  const at::Tensor& intrinsics,
                                                                  const c10::optional<at::Tensor>& extrinsics,
                                                                  const c10::optional<at::Tensor>& lengths,
                                                                  int64_t height, int64_t width);

// ---- sparse_depth -------------------------------------------------------------------------------------------------
// Sparse depth map of projected points.
// Args:
//   pix     [B, N] int64 flat pixel indices in [-1, H * W), -1 = no pixel
//   depth   [B, N] float32/float64; points with a depth that is not finite and > 0 are ignored
//   height, width  > 0
//   reduce  "min" (z-buffer: the nearest point wins) or "mean" (average depth of the pixel's points)
// Returns (depth_map, mask), both [B, 1, H, W]: depth_map of the dtype of depth, 0 where empty; mask bool, true
// where at least one point landed.
void check_sparse_depth_inputs(const at::Tensor& pix, const at::Tensor& depth, int64_t height, int64_t width,
                               c10::string_view reduce);

std::tuple<at::Tensor, at::Tensor> sparse_depth_cpu(const at::Tensor& pix, const at::Tensor& depth, int64_t height,
                                                    int64_t width, c10::string_view reduce);

// ---- scatter_to_image / gather_from_image ----------------------------------------------------------------------
// Shared by the pixel ops: pix must be int64 [B, N] on `device`; values in [-1, P) are checked on the CPU.
void check_pix(const at::Tensor& pix, const char* op, int64_t B, int64_t N, const at::Device& device);
void check_pix_values_cpu(const at::Tensor& pix, const char* op, int64_t P);
// "sum" | "mean" | "max" (ValueError otherwise).
Reduce parse_scatter_reduce(c10::string_view reduce, const char* op);

// Scatters point features into an image.
// Args:
//   features  [B, C, N] float16/bfloat16/float32/float64
//   pix       [B, N] int64 in [-1, H * W), -1 = dropped
//   height, width  > 0
//   reduce    "sum" | "mean" | "max" over the points of a pixel
// Returns [B, C, H, W] contiguous, dtype of features; pixels without points are 0. float16/bfloat16 accumulate
// in float32.
void check_scatter_to_image_inputs(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                                   c10::string_view reduce);

// Gradient of scatter_to_image w.r.t. features.
// Args:
//   grad_out  [B, C, H, W], any strides (read in place when rows fold into pixels, see image_view.h)
//   pix       [B, N] int64
//   features  [B, C, N] and out [B, C, H, W] (the forward's input and result): needed for "max" only
// Returns grad_features [B, C, N], dtype of grad_out: "sum" grad_out at the point's pixel, "mean" that divided by
// the pixel's point count, "max" shared evenly among the points equal to the maximum; 0 where pix == -1.
void check_scatter_to_image_backward_inputs(const at::Tensor& grad_out, const at::Tensor& pix,
                                            const c10::optional<at::Tensor>& features,
                                            const c10::optional<at::Tensor>& out, c10::string_view reduce);

// Reads image pixels at the points.
// Args:
//   image  [B, C, H, W] float16/bfloat16/float32/float64, any strides (see image_view.h)
//   pix    [B, N] int64 in [-1, H * W)
// Returns [B, C, N] contiguous, dtype of image: image[b, :, pix[b, n]], 0 where pix == -1.
void check_gather_from_image_inputs(const at::Tensor& image, const at::Tensor& pix);

// Gradient of gather_from_image w.r.t. image: grad_image[b, c, p] = sum of grad_out[b, c, n] over pix[b, n] == p.
// Args: grad_out [B, C, N], pix [B, N] int64, height/width of the image. Returns [B, C, H, W] contiguous.
void check_gather_from_image_backward_inputs(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height,
                                             int64_t width);

at::Tensor scatter_to_image_cpu(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                                c10::string_view reduce);
at::Tensor scatter_to_image_backward_cpu(const at::Tensor& grad_out, const at::Tensor& pix,
                                         const c10::optional<at::Tensor>& features,
                                         const c10::optional<at::Tensor>& out, c10::string_view reduce);
at::Tensor gather_from_image_cpu(const at::Tensor& image, const at::Tensor& pix);
at::Tensor gather_from_image_backward_cpu(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height,
                                          int64_t width);

#ifdef PF_WITH_CUDA
namespace cuda {
struct PixelSegments;
}
// The points of pix [B, N] (contiguous, CUDA) grouped by pixel, sorted on the current stream
// (scatter_cuda.cpp; layout in scatter_launch.h); scratch holds their storage. Needs B * N > 0.
cuda::PixelSegments pixel_segments_cuda(const at::Tensor& pix, int64_t P, at::Tensor& scratch, const char* op);

std::tuple<at::Tensor, at::Tensor, at::Tensor> project_points_cuda(const at::Tensor& points,
                                                                   const at::Tensor& intrinsics,
                                                                   const c10::optional<at::Tensor>& extrinsics,
                                                                   const c10::optional<at::Tensor>& lengths,
                                                                   int64_t height, int64_t width);
std::tuple<at::Tensor, at::Tensor> sparse_depth_cuda(const at::Tensor& pix, const at::Tensor& depth, int64_t height,
                                                     int64_t width, c10::string_view reduce);
at::Tensor scatter_to_image_cuda(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                                 c10::string_view reduce);
at::Tensor scatter_to_image_backward_cuda(const at::Tensor& grad_out, const at::Tensor& pix,
                                          const c10::optional<at::Tensor>& features,
                                          const c10::optional<at::Tensor>& out, c10::string_view reduce);
at::Tensor gather_from_image_cuda(const at::Tensor& image, const at::Tensor& pix);
at::Tensor gather_from_image_backward_cuda(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height,
                                           int64_t width);
#endif

// ---- densify ------------------------------------------------------------------------------------------------------
// Dense fill of an H x W grid from sparse points in pixel coordinates: per pixel and per angular sector the nearest
// valid point (points in a narrow distance band beyond it averaged in), then their inverse-distance weighted mean
// (rules in densify_common.h, spec pointfusion.reference.densify).
// Args:
//   uv       [B, N, 2] float16/bfloat16/float32/float64: (u column, v row), pixel centres at integers
//   depth    [B, N] same dtype and device
//   lengths  optional int64 [B]: valid points per cloud (default N)
//   height, width  > 0
//   sectors  1, 4 or 8; power finite, >= 0
// Returns (dense, distance), both [B, 1, H, W] of the dtype of uv: the fill (0 for a cloud without a valid point)
// and the distance in pixels to the nearest valid point (inf there). A point is valid when inside lengths, finite,
// depth > 0 and uv inside [-0.5, W - 0.5) x [-0.5, H - 0.5). float16/bfloat16 are computed in float32. No autograd.
void check_densify_inputs(const at::Tensor& uv, const at::Tensor& depth, const c10::optional<at::Tensor>& lengths,
                          int64_t height, int64_t width, int64_t sectors, double power);

std::tuple<at::Tensor, at::Tensor> densify_cpu(const at::Tensor& uv, const at::Tensor& depth,
                                               const c10::optional<at::Tensor>& lengths, int64_t height, int64_t width,
                                               int64_t sectors, double power);
#ifdef PF_WITH_CUDA
std::tuple<at::Tensor, at::Tensor> densify_cuda(const at::Tensor& uv, const at::Tensor& depth,
                                                const c10::optional<at::Tensor>& lengths, int64_t height, int64_t width,
                                                int64_t sectors, double power);
#endif

// ---- fkaconv: the alignment MLP + aggregation of FKAConv (docs/fkaconv.md) ------------------------------------
// Rows are support points (b, m) with K neighbour entries each; S kernel elements. Common arguments:
//   u      [B, M, K, 3] float32/float64: centred neighbour coordinates divided by the radius
//   w      [B, M, K] same dtype: distance weights
//   idx    [B, M, K] int64: neighbour indices; an entry is valid iff idx >= 0 (-1 = none). Invalid entries are
//          computed with u = 0, w = 0 (whatever the tensors hold), are left out of the statistics and of the
//          gather, and get zero gradients. CPU: values must lie in [-1, N) (N only for the aggregate ops).
//   fc1    [S, 3]; fc2, fc3 [S, 2S]: the 1x1 layers (columns S.. act on the row's max-pooled features)
//   norm1, norm2 [B, 3, S]: per-sample (mean, scale, shift) of the normalised layers 1 and 2:
//          h = relu((z - mean) * scale + shift)
// All floating tensors share one dtype and one device. The CUDA kernels support S = 16 only.
// Everything is deterministic; backward ops recompute the MLP intermediates from u, w and the weights.

// Input checks shared by both backends (messages mirrored by the fake kernels in pointfusion/ops/fkaconv.py).
void check_fkaconv_inputs(const char* op, const at::Tensor* x, const at::Tensor& u, const at::Tensor& w,
                          const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                          const at::Tensor* norm2, const at::Tensor* fc3);
// The rest of the preparation both backends share (the saved and gradient tensors' checks, the CPU idx values,
// contiguous inputs, outputs, the partials' reduction): fkaconv_args.h.

// Per-row statistics of the layer-2 pre-activations z2 over the valid entries of each row.
// Returns (mean, m2), both [B, M, S]: the mean and the sum of squared deviations from it (Chan's partials;
// 0 for a row without valid entries).
std::tuple<at::Tensor, at::Tensor> fkaconv_stats_cpu(const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                                     const at::Tensor& fc1, const at::Tensor& norm1,
                                                     const at::Tensor& fc2);
// Backward of fkaconv_stats. mean is the saved forward output. Returns (grad_u, grad_w, grad_fc1,
// grad_norm1, grad_fc2) with the shapes of (u, w, fc1, norm1, fc2).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> fkaconv_stats_backward_cpu(
    const at::Tensor& grad_mean, const at::Tensor& grad_m2, const at::Tensor& mean, const at::Tensor& u,
    const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2);
// F[b, m, s, c] = sum_k x[b, idx[b, m, k], c] * A[b, m, k, s], A the alignment weights of the MLP.
//   x [B, N, Cin] (points-major). Returns F [B, M, S, Cin]; 0 for a row without valid entries.
at::Tensor fkaconv_aggregate_cpu(const at::Tensor& x, const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                 const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                 const at::Tensor& norm2, const at::Tensor& fc3);
// Backward of fkaconv_aggregate: grad_F [B, M, S, Cin]. Returns (grad_x, grad_u, grad_w, grad_fc1, grad_norm1,
// grad_fc2, grad_norm2, grad_fc3) with the shapes of the corresponding inputs.
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
fkaconv_aggregate_backward_cpu(const at::Tensor& grad_F, const at::Tensor& x, const at::Tensor& u, const at::Tensor& w,
                               const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1,
                               const at::Tensor& fc2, const at::Tensor& norm2, const at::Tensor& fc3);

#ifdef PF_WITH_CUDA
std::tuple<at::Tensor, at::Tensor> fkaconv_stats_cuda(const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                                      const at::Tensor& fc1, const at::Tensor& norm1,
                                                      const at::Tensor& fc2);
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> fkaconv_stats_backward_cuda(
    const at::Tensor& grad_mean, const at::Tensor& grad_m2, const at::Tensor& mean, const at::Tensor& u,
    const at::Tensor& w, const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2);
at::Tensor fkaconv_aggregate_cuda(const at::Tensor& x, const at::Tensor& u, const at::Tensor& w, const at::Tensor& idx,
                                  const at::Tensor& fc1, const at::Tensor& norm1, const at::Tensor& fc2,
                                  const at::Tensor& norm2, const at::Tensor& fc3);
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
fkaconv_aggregate_backward_cuda(const at::Tensor& grad_F, const at::Tensor& x, const at::Tensor& u, const at::Tensor& w,
                                const at::Tensor& idx, const at::Tensor& fc1, const at::Tensor& norm1,
                                const at::Tensor& fc2, const at::Tensor& norm2, const at::Tensor& fc3);
#endif

}  // namespace pointfusion
