// An image [B, C, H, W] addressed as [B, C, P = H * W]: element (b, c, p) at b * sB + c * sC + p * sP. Both
// contiguous (NCHW) and channels-last (NHWC) images are read in place; any other layout is copied to NCHW.
#pragma once

#include <ATen/core/Tensor.h>

namespace pointfusion {

struct ImageView {
  at::Tensor tensor;  // the image, or its contiguous copy
  int64_t sB, sC, sP;
  bool channels_last() const { return sC == 1 && tensor.size(1) > 1; }
};

inline ImageView image_view(const at::Tensor& image) {
  at::Tensor t = image;
  if (!t.is_contiguous() && !t.is_contiguous(at::MemoryFormat::ChannelsLast)) t = t.contiguous();
  // In both layouts stride(2) == W * stride(3) whenever H, W > 1, so p = h * W + w sits at p * stride(3).
  // A size-1 dimension may carry any stride: with W == 1, p = h and its stride is stride(2).
  const int64_t sP = t.size(3) == 1 ? t.stride(2) : t.stride(3);
  return ImageView{t, t.stride(0), t.stride(1), sP};
}

}  // namespace pointfusion
