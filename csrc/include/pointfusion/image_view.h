// An image [B, C, H, W] addressed as [B, C, P = H * W]: element (b, c, p) at b * sB + c * sC + p * sP. Read in
// place whenever a row folds into its pixels, stride(2) == W * stride(3): contiguous (NCHW) and channels-last
// images, channel or batch slices, expanded gradients. Other layouts (spatial crops) are copied to NCHW.
#pragma once

#include <ATen/core/Tensor.h>

namespace pointfusion {

struct ImageView {
  at::Tensor tensor;  // the image, or its contiguous copy
  int64_t sB, sC, sP;
  bool channels_last() const { return sC == 1 && tensor.size(1) > 1; }
};

inline ImageView image_view(const at::Tensor& image) {
  const int64_t H = image.size(2), W = image.size(3);
  // A size-1 dimension may carry any stride: with W == 1, p = h and its stride is stride(2).
  const at::Tensor t = (H == 1 || W == 1 || image.stride(2) == W * image.stride(3)) ? image : image.contiguous();
  const int64_t sP = W == 1 ? t.stride(2) : t.stride(3);
  return ImageView{t, t.stride(0), t.stride(1), sP};
}

}  // namespace pointfusion
