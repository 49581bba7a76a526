// CPU kernels of pointfusion::scatter_to_image and pointfusion::gather_from_image (and their backward ops), and
// their registration. Deterministic: every reduction visits the points of a pixel in increasing index.
#include <ATen/ATen.h>
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <limits>
#include <vector>

#include "pointfusion/checks.h"
#include "pointfusion/image_view.h"
#include "pointfusion/ops.h"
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
  const int64_t B = features.size(0), C = features.size(1), N = features.size(2);
  const at::Tensor f = features.contiguous();
  const at::Tensor px = pix.contiguous();
  at::Tensor out = at::empty({B, C, height, width}, f.options());
  if (out.numel() == 0) return out;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, f.scalar_type(), "pointfusion::scatter_cpu", [&] {
    scatter_cpu_impl<scalar_t>(f.data_ptr<scalar_t>(), px.data_ptr<int64_t>(), B, C, N, height * width, reduce,
                               out.data_ptr<scalar_t>());
  });
  return out;
}

at::Tensor gather_cpu(const at::Tensor& image, const at::Tensor& pix, bool divide_by_count) {
  const ImageView img = image_view(image);
  const int64_t B = image.size(0), C = image.size(1), N = pix.size(1), P = image.size(2) * image.size(3);
  const at::Tensor px = pix.contiguous();
  at::Tensor out = at::empty({B, C, N}, image.options().memory_format(at::MemoryFormat::Contiguous));
  if (out.numel() == 0) return out;
  const std::vector<int64_t> counts = divide_by_count ? pixel_counts(px.data_ptr<int64_t>(), B, N, P)
                                                      : std::vector<int64_t>();
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, image.scalar_type(), "pointfusion::gather_cpu", [&] {
    const scalar_t* src = img.tensor.data_ptr<scalar_t>();
    if (divide_by_count) {
      gather_cpu_impl<scalar_t, true>(src, img.sB, img.sC, img.sP, px.data_ptr<int64_t>(), counts.data(), B, C, N, P,
                                      out.data_ptr<scalar_t>());
    } else {
      gather_cpu_impl<scalar_t, false>(src, img.sB, img.sC, img.sP, px.data_ptr<int64_t>(), nullptr, B, C, N, P,
                                       out.data_ptr<scalar_t>());
    }
  });
  return out;
}

}  // namespace

at::Tensor scatter_to_image_cpu(const at::Tensor& features, const at::Tensor& pix, int64_t height, int64_t width,
                                c10::string_view reduce) {
  constexpr const char* op = "scatter_to_image";
  check_scatter_to_image_inputs(features, pix, height, width, reduce);
  TORCH_INTERNAL_ASSERT(features.device().is_cpu());
  check_pix_values_cpu(pix, op, height * width);
  return scatter_cpu(features, pix, height, width, parse_scatter_reduce(reduce, op));
}

at::Tensor scatter_to_image_backward_cpu(const at::Tensor& grad_out, const at::Tensor& pix,
                                         const c10::optional<at::Tensor>& features,
                                         const c10::optional<at::Tensor>& out, c10::string_view reduce) {
  constexpr const char* op = "_scatter_to_image_backward";
  check_scatter_to_image_backward_inputs(grad_out, pix, features, out, reduce);
  TORCH_INTERNAL_ASSERT(grad_out.device().is_cpu());
  const int64_t B = grad_out.size(0), C = grad_out.size(1), N = pix.size(1);
  const int64_t P = grad_out.size(2) * grad_out.size(3);
  check_pix_values_cpu(pix, op, P);
  const Reduce r = parse_scatter_reduce(reduce, op);
  if (r != Reduce::Max) return gather_cpu(grad_out, pix, r == Reduce::Mean);
  const ImageView g = image_view(grad_out);
  const at::Tensor f = features->contiguous();
  const at::Tensor o = out->contiguous();
  const at::Tensor px = pix.contiguous();
  at::Tensor grad_features = at::empty({B, C, N}, f.options());
  if (grad_features.numel() == 0) return grad_features;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, f.scalar_type(), "pointfusion::scatter_max_bwd_cpu", [&] {
    scatter_max_backward_cpu_impl<scalar_t>(g.tensor.data_ptr<scalar_t>(), g.sB, g.sC, g.sP, f.data_ptr<scalar_t>(),
                                            o.data_ptr<scalar_t>(), px.data_ptr<int64_t>(), B, C, N, P,
                                            grad_features.data_ptr<scalar_t>());
  });
  return grad_features;
}

at::Tensor gather_from_image_cpu(const at::Tensor& image, const at::Tensor& pix) {
  check_gather_from_image_inputs(image, pix);
  TORCH_INTERNAL_ASSERT(image.device().is_cpu());
  check_pix_values_cpu(pix, "gather_from_image", image.size(2) * image.size(3));
  return gather_cpu(image, pix, false);
}

at::Tensor gather_from_image_backward_cpu(const at::Tensor& grad_out, const at::Tensor& pix, int64_t height,
                                          int64_t width) {
  check_gather_from_image_backward_inputs(grad_out, pix, height, width);
  TORCH_INTERNAL_ASSERT(grad_out.device().is_cpu());
  check_pix_values_cpu(pix, "_gather_from_image_backward", height * width);
  return scatter_cpu(grad_out, pix, height, width, Reduce::Sum);
}

TORCH_LIBRARY_IMPL(pointfusion, CPU, m) {
  m.impl("scatter_to_image", &scatter_to_image_cpu);
  m.impl("_scatter_to_image_backward", &scatter_to_image_backward_cpu);
  m.impl("gather_from_image", &gather_from_image_cpu);
  m.impl("_gather_from_image_backward", &gather_from_image_backward_cpu);
}

}  // namespace pointfusion
