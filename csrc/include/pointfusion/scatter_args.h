// Host-side preparation of the pixel ops (pointfusion::scatter_to_image, pointfusion::gather_from_image and their
// backward ops) shared by their CPU glue (csrc/cpu/scatter_cpu.cpp) and CUDA glue (csrc/cuda/scatter_cuda.cpp).
// Per op an entry (the input checks of ops.h, the dispatch assertion that the inputs are on `backend`, and on the
// CPU the pix values check), and per kind of kernel its contiguous inputs and outputs. Torch headers, no CUDA:
// each backend adds only what is its own (device guard, stream, the kernels). Defined in csrc/scatter.cpp.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/DeviceType.h>
#include <c10/util/string_view.h>

#include "pointfusion/image_view.h"
#include "pointfusion/scatter_common.h"

namespace pointfusion {

// ---- entries: every check of the op; they return what the glue needs to choose its kernel
Reduce scatter_to_image_entry(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                              c10::string_view reduce, c10::DeviceType backend);
Reduce scatter_to_image_backward_entry(const at::Tensor& grad_out, const at::Tensor& pix,
                                       const c10::optional<at::Tensor>& features, const c10::optional<at::Tensor>& out,
                                       c10::string_view reduce, c10::DeviceType backend);
void gather_from_image_entry(const at::Tensor& image, const at::Tensor& pix, c10::DeviceType backend);
void gather_from_image_backward_entry(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height, int64_t width,
                                      c10::DeviceType backend);

// ---- kernel arguments (inputs already checked by an entry)
// The reduce-scatter of values [B, C, N] into out [B, C, H, W] (contiguous, uninitialised).
struct ScatterArgs {
  int64_t B, C, N, P;
  at::Tensor values, pix, out;  // values, pix contiguous
};
ScatterArgs scatter_args(const at::Tensor& values, const at::Tensor& pix, int64_t height, int64_t width);

// The gather of image [B, C, H, W] (read in place where image_view allows) at pix into out [B, C, N].
struct GatherArgs {
  ImageView image;
  int64_t B, C, N, P;
  at::Tensor pix, out;  // pix contiguous; out contiguous, uninitialised
};
GatherArgs gather_args(const at::Tensor& image, const at::Tensor& pix);

// The gradient of the "max" scatter: grad [B, C, H, W] (an image view), the forward's features [B, C, N] and
// out [B, C, H, W], into grad_features [B, C, N].
struct ScatterMaxBackwardArgs {
  ImageView grad;
  int64_t B, C, N, P;
  at::Tensor features, out, pix, grad_features;  // contiguous; grad_features uninitialised
};
ScatterMaxBackwardArgs scatter_max_backward_args(const at::Tensor& grad_out, const at::Tensor& pix,
                                                 const at::Tensor& features, const at::Tensor& out);

}  // namespace pointfusion
