// CPU kernels of pointfusion::scatter_to_image and pointfusion::gather_from_image (and their backward ops), and
// their registration. Deterministic: every reduction visits the points of a pixel in increasing index.
#include <ATen/ATen.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <limits>
#include <vector>

#include "pointfusion/image_view.h"
#include "pointfusion/ops.h"
#include "pointfusion/scatter_args.h"
#include "pointfusion/scatter_common.h"

namespace pointfusion {
namespace {

int64_t row_grain(int64_t work_per_row) { return std::max<int64_t>(1, 65536 / std::max<int64_t>(work_per_row, 1)); }

// Points per pixel, [B, P] (padded with nothing: pix == -1 counts nowhere).
std::vector<int64_t> pixel_counts(const int64_t* pix, int64_t B, int64_t N, int64_t P) {
  std::vector<int64_t> counts(B * P, 0);
  at::parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b)
      for (int64_t n = 0; n < N; ++n) {
        const int64_t p = checked_pix(pix[b * N + n], P);
        if (p >= 0) ++counts[b * P + p];
      }
  });
  return counts;
}

// Parallel over the B * C rows; one row accumulates its N points into a P-long buffer of the accumulator type
// (float for float16/bfloat16), then writes the row of the image.
template <typename T>
void scatter_cpu_impl(const T* features,    // [B, C, N]
                      const int64_t* pix,   // [B, N]
                      int64_t B, int64_t C, int64_t N, int64_t P, Reduce reduce,
                      T* out) {             // [B, C, P]
  using A = at::opmath_type<T>;
  const std::vector<int64_t> counts = reduce == Reduce::Sum ? std::vector<int64_t>() : pixel_counts(pix, B, N, P);
  const A init = reduce == Reduce::Max ? -std::numeric_limits<A>::infinity() : A(0);
  at::parallel_for(0, B * C, row_grain(N + P), [&](int64_t begin, int64_t end) {
    std::vector<A> acc(P);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / C;
      const T* f = features + row * N;
      const int64_t* px = pix + b * N;
      std::fill(acc.begin(), acc.end(), init);
      for (int64_t n = 0; n < N; ++n) {
        const int64_t p = checked_pix(px[n], P);
        if (p < 0) continue;
        const A v = static_cast<A>(f[n]);
        acc[p] = reduce == Reduce::Max ? max_nan(acc[p], v) : acc[p] + v;
      }
      T* o = out + row * P;
      if (reduce == Reduce::Sum) {
        for (int64_t p = 0; p < P; ++p) o[p] = static_cast<T>(acc[p]);
      } else {
        const int64_t* cnt = counts.data() + b * P;
        for (int64_t p = 0; p < P; ++p)
          o[p] = cnt[p] == 0 ? T(0) : static_cast<T>(reduce == Reduce::Mean ? acc[p] / A(cnt[p]) : acc[p]);
      }
    }
  });
}

// out[b, c, n] = image[b, c, pix[b, n]] (divided by counts[b, pix] when kDivide), 0 where pix == -1. The read is
// clamped to pixel 0 and then masked, so the loop has no data-dependent branch.
template <typename T, bool kDivide>
void gather_cpu_impl(const T* image, int64_t sB, int64_t sC, int64_t sP,  // [B, C, P] strided
                     const int64_t* pix,     // [B, N]
                     const int64_t* counts,  // [B, P] (kDivide) or nullptr
                     int64_t B, int64_t C, int64_t N, int64_t P,
                     T* out) {               // [B, C, N]
  using A = at::opmath_type<T>;
  at::parallel_for(0, B * C, row_grain(N), [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / C, c = row % C;
      const T* img = image + b * sB + c * sC;
      const int64_t* px = pix + b * N;
      T* o = out + row * N;
      for (int64_t n = 0; n < N; ++n) {
        const int64_t p = checked_pix(px[n], P);
        const int64_t q = p < 0 ? 0 : p;
        T v = img[q * sP];
        if (kDivide) v = static_cast<T>(static_cast<A>(v) / A(counts[b * P + q]));
        o[n] = p < 0 ? T(0) : v;
      }
    }
  });
}

// Gradient of the "max" scatter: each point equal to its pixel's maximum gets grad / (number of such points).
// Per row, a first pass counts the ties per pixel, a second writes the gradient and clears the counts again.
template <typename T>
void scatter_max_backward_cpu_impl(const T* grad, int64_t sB, int64_t sC, int64_t sP,  // [B, C, P] strided
                                   const T* features,  // [B, C, N]
                                   const T* out,       // [B, C, P]: the forward's result
                                   const int64_t* pix, int64_t B, int64_t C, int64_t N, int64_t P,
                                   T* grad_features) {  // [B, C, N]
  using A = at::opmath_type<T>;
  at::parallel_for(0, B * C, row_grain(2 * N), [&](int64_t begin, int64_t end) {
    std::vector<int64_t> ties(P, 0);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / C, c = row % C;
      const T* f = features + row * N;
      const T* o = out + row * P;
      const T* g = grad + b * sB + c * sC;
      const int64_t* px = pix + b * N;
      for (int64_t n = 0; n < N; ++n) {
        const int64_t p = checked_pix(px[n], P);
        if (p >= 0 && f[n] == o[p]) ++ties[p];
      }
      T* gf = grad_features + row * N;
      for (int64_t n = 0; n < N; ++n) {
        const int64_t p = checked_pix(px[n], P);
        gf[n] = (p >= 0 && f[n] == o[p]) ? static_cast<T>(static_cast<A>(g[p * sP]) / A(ties[p])) : T(0);
      }
      for (int64_t n = 0; n < N; ++n) {
        const int64_t p = checked_pix(px[n], P);
        if (p >= 0) ties[p] = 0;
      }
    }
  });
}

at::Tensor scatter_cpu(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                       Reduce reduce) {
  const ScatterArgs a = scatter_args(features, pix, height, width);
  if (a.out.numel() == 0) return a.out;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, a.values.scalar_type(), "pointfusion::scatter_cpu", [&] {
    scatter_cpu_impl<scalar_t>(a.values.data_ptr<scalar_t>(), a.pix.data_ptr<int64_t>(), a.B, a.C, a.N, a.P, reduce,
                               a.out.data_ptr<scalar_t>());
  });
  return a.out;
}

at::Tensor gather_cpu(const at::Tensor& image, const at::Tensor& pix, bool divide_by_count) {
  const GatherArgs a = gather_args(image, pix);
  if (a.out.numel() == 0) return a.out;
  const int64_t* px = a.pix.data_ptr<int64_t>();
  const std::vector<int64_t> counts = divide_by_count ? pixel_counts(px, a.B, a.N, a.P) : std::vector<int64_t>();
  const ImageView& img = a.image;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, image.scalar_type(), "pointfusion::gather_cpu", [&] {
    const scalar_t* src = img.tensor.data_ptr<scalar_t>();
    if (divide_by_count) {
      gather_cpu_impl<scalar_t, true>(src, img.sB, img.sC, img.sP, px, counts.data(), a.B, a.C, a.N, a.P,
                                      a.out.data_ptr<scalar_t>());
    } else {
      gather_cpu_impl<scalar_t, false>(src, img.sB, img.sC, img.sP, px, nullptr, a.B, a.C, a.N, a.P,
                                       a.out.data_ptr<scalar_t>());
    }
  });
  return a.out;
}

}  // namespace

at::Tensor scatter_to_image_cpu(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                                c10::string_view reduce) {
  const Reduce r = scatter_to_image_entry(features, pix, height, width, reduce, c10::DeviceType::CPU);
  return scatter_cpu(features, pix, height, width, r);
}

at::Tensor scatter_to_image_backward_cpu(const at::Tensor& grad_out, const at::Tensor& pix,
                                         const c10::optional<at::Tensor>& features,
                                         const c10::optional<at::Tensor>& out, c10::string_view reduce) {
  const Reduce r = scatter_to_image_backward_entry(grad_out, pix, features, out, reduce, c10::DeviceType::CPU);
  if (r != Reduce::Max) return gather_cpu(grad_out, pix, r == Reduce::Mean);
  const ScatterMaxBackwardArgs a = scatter_max_backward_args(grad_out, pix, *features, *out);
  if (a.grad_features.numel() == 0) return a.grad_features;
  const ImageView& g = a.grad;
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, a.features.scalar_type(), "pointfusion::scatter_max_bwd_cpu", [&] {
        scatter_max_backward_cpu_impl<scalar_t>(g.tensor.data_ptr<scalar_t>(), g.sB, g.sC, g.sP,
                                                a.features.data_ptr<scalar_t>(), a.out.data_ptr<scalar_t>(),
                                                a.pix.data_ptr<int64_t>(), a.B, a.C, a.N, a.P,
                                                a.grad_features.data_ptr<scalar_t>());
      });
  return a.grad_features;
}

at::Tensor gather_from_image_cpu(const at::Tensor& image, const at::Tensor& pix) {
  gather_from_image_entry(image, pix, c10::DeviceType::CPU);
  return gather_cpu(image, pix, false);
}

at::Tensor gather_from_image_backward_cpu(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height,
                                          int64_t width) {
  gather_from_image_backward_entry(grad_out, pix, height, width, c10::DeviceType::CPU);
  return scatter_cpu(grad_out, pix, height, width, Reduce::Sum);
}

TORCH_LIBRARY_IMPL(pointfusion, CPU, m) {
  m.impl("scatter_to_image", &scatter_to_image_cpu);
  m.impl("_scatter_to_image_backward", &scatter_to_image_backward_cpu);
  m.impl("gather_from_image", &gather_from_image_cpu);
  m.impl("_gather_from_image_backward", &gather_from_image_backward_cpu);
}

}  // namespace pointfusion
