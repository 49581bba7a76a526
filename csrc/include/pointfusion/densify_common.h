// Dense fill maths shared by the CPU kernel (densify_cpu.cpp) and the CUDA kernels (densify_kernel.cu): the point
// validity rule, the uniform bucket grid and the exact per-pixel sector-nearest search, so both backends choose
// the same point for every pixel and sector (spec: pointfusion.reference.densify, docs/ops_densify.md).
//
// Pixel (i, j) (row i, column j) has its centre at (u, v) = (j, i). For a valid point p and the pixel centre q:
//   dx = u_p - j, dy = v_p - i, d2 = dx * dx + dy * dy (each product and sum rounded on its own, never fused),
//   sector: 1 sector: 0; 4: (dx < 0) + 2 (dy < 0); 8: 2 * quadrant + (|dx| < |dy|).
// Per sector the valid point of the smallest d2 wins (ties: the lower point index). The fill is
//   dense = sum_s w_s z_s / sum_s w_s,  w_s = ((d2_min + 1e-12) / (d2_s + 1e-12))^(power / 2)
// (the spec's (d2_s + 1e-12)^(-power / 2) divided by that of the nearest point: the same ratio, but it cannot
// overflow for a large power), summed in sector order; distance = sqrt(d2_min).
//
// The grid: square cells of cs x cs pixels (cs an integer, so cell edges sit on pixel edges, half-integers, and
// every pixel centre is >= 0.5 px away from its cell's edges); cell (gx, gy) holds the valid points with
// floor((u + 0.5) / cs) = gx and floor((v + 0.5) / cs) = gy (computed in double: exact for the coordinates of any
// grid a pixel index can address). The search visits rings of cells around the pixel's cell (ring r: Chebyshev
// distance r) and stops for a sector once its best point is closer than any point outside the visited block can
// be, the block has reached the grid's edges on the sector's sides, or the grid's count table says the sector's
// quadrant holds no further point outside the block.
#pragma once

#include <cmath>
#include <cstdint>

#include "pointfusion/common.h"
#include "pointfusion/projection_common.h"  // pf_add, pf_mul, pf_isfinite

namespace pointfusion {

// The weight floor of the spec: (d2 + kDensifyEps), so a point on a pixel centre reproduces its depth.
constexpr double kDensifyEps = 1e-12;

// Valid point of an H x W grid: finite coordinates and depth, depth > 0, inside [-0.5, W - 0.5) x [-0.5, H - 0.5).
template <typename T>
PF_HOST_DEVICE inline bool densify_point_valid(T u, T v, T z, int64_t H, int64_t W) {
  return pf_isfinite(u) && pf_isfinite(v) && pf_isfinite(z) && z > T(0) && u >= T(-0.5) && u < T(double(W) - 0.5) &&
         v >= T(-0.5) && v < T(double(H) - 0.5);
}

// Cell coordinate of a valid point's coordinate c (u or v) for cells of cs pixels, clamped to [0, G).
PF_HOST_DEVICE inline int64_t densify_cell(double c, int64_t cs, int64_t G) {
#if defined(__CUDA_ARCH__)
  int64_t g = int64_t(::floor((c + 0.5) / double(cs)));
#else
  int64_t g = int64_t(std::floor((c + 0.5) / double(cs)));
#endif
  return g < 0 ? 0 : (g >= G ? G - 1 : g);
}

// Cell size (pixels) for N points in an H x W grid: about kPointsPerCell points per cell when they are spread
// evenly; at least 1, at most max(H, W).
inline int64_t densify_cell_size(int64_t H, int64_t W, int64_t N) {
  constexpr double kPointsPerCell = 2.0;  // measured at 228x304 (500 / 20k / 100k points): 1, 2 and 3 are close
  const double area = double(H) * double(W) * kPointsPerCell / double(N > 0 ? N : 1);
  int64_t cs = int64_t(std::lround(std::sqrt(area)));
  const int64_t side = H > W ? H : W;
  return cs < 1 ? 1 : (cs > side ? side : cs);
}

// One cloud's grid, read by densify_pixel. Points are sorted by cell (row-major cells), in global arrays;
// cell_start holds global offsets into them.
template <typename T>
struct DensifyGrid {
  const T* u;                  // [points] sorted by cell
  const T* v;
  const T* z;
  const int64_t* idx;          // [points]: the point's index within its cloud (for ties)
  const int64_t* cell_start;   // [GH * GW + 1]: the points of cell c are [cell_start[c], cell_start[c + 1])
  const int64_t* counts;       // [(GH + 1) * (GW + 1)]: counts[(y) * (GW + 1) + x] = points in cells < x, < y
  int64_t GW, GH, cs;
};

// Points in the cells [x0, x1] x [y0, y1] (inclusive, inside the grid; empty when x0 > x1 or y0 > y1).
template <typename T>
PF_HOST_DEVICE inline int64_t densify_rect_count(const DensifyGrid<T>& g, int64_t x0, int64_t x1, int64_t y0,
                                                 int64_t y1) {
  if (x0 > x1 || y0 > y1) return 0;
  const int64_t s = g.GW + 1;
  return g.counts[(y1 + 1) * s + x1 + 1] - g.counts[y0 * s + x1 + 1] - g.counts[(y1 + 1) * s + x0] +
         g.counts[y0 * s + x0];
}

// Running best point of every sector of one pixel. S = 1, 4 or 8.
template <typename T, int S>
struct DensifyBest {
  T d2[S];
  T z[S];
  int64_t idx[S];
};

// Sector mask (bit s = sector s) of the points of the quadrants in qmask (bit q = quadrant q = (dx<0)+2(dy<0)).
template <int S>
PF_HOST_DEVICE inline unsigned densify_sector_mask(unsigned qmask) {
  if (S == 1) return qmask != 0u ? 1u : 0u;
  if (S == 4) return qmask;
  unsigned m = 0u;
  for (int q = 0; q < 4; ++q)
    if (qmask & (1u << q)) m |= 3u << (2 * q);
  return m;
}

// Offers the points [p0, p1) of the grid to the pixel centre (qj, qi).
template <typename T, int S>
PF_HOST_DEVICE inline void densify_scan(const DensifyGrid<T>& g, int64_t p0, int64_t p1, T qj, T qi,
                                        DensifyBest<T, S>& best) {
  for (int64_t p = p0; p < p1; ++p) {
    const T dx = pf_add(g.u[p], -qj);
    const T dy = pf_add(g.v[p], -qi);
    const T d2 = pf_add(pf_mul(dx, dx), pf_mul(dy, dy));
    int sec = 0;
    if (S >= 4) sec = int(dx < T(0)) + 2 * int(dy < T(0));
    if (S == 8) {
      const T ax = dx < T(0) ? -dx : dx, ay = dy < T(0) ? -dy : dy;
      sec = 2 * sec + int(ax < ay);
    }
#if defined(__CUDA_ARCH__)
    const int64_t n = g.idx[p];
#pragma unroll
    for (int s = 0; s < S; ++s) {  // static indices: the running best stays in registers on the GPU
      if (s == sec && (d2 < best.d2[s] || (d2 == best.d2[s] && n < best.idx[s]))) {
        best.d2[s] = d2;
        best.z[s] = g.z[p];
        best.idx[s] = n;
      }
    }
#else
    if (d2 <= best.d2[sec]) {  // rare: most points lose on distance alone
      const int64_t n = g.idx[p];
      if (d2 < best.d2[sec] || n < best.idx[sec]) {
        best.d2[sec] = d2;
        best.z[sec] = g.z[p];
        best.idx[sec] = n;
      }
    }
#endif
  }
}

// The fill of pixel (i, j) from the grid of its cloud: writes dense and distance (0 / inf without a valid point).
template <typename T, int S>
PF_HOST_DEVICE inline void densify_pixel(const DensifyGrid<T>& g, int64_t i, int64_t j, T power, T* dense,
                                         T* distance) {
  const T inf = T(INFINITY);
  DensifyBest<T, S> best;
#pragma unroll
  for (int s = 0; s < S; ++s) {
    best.d2[s] = inf;
    best.z[s] = T(0);
    best.idx[s] = INT64_MAX;
  }
  const T qj = T(j), qi = T(i);
  const int64_t cs = g.cs, cx = j / cs, cy = i / cs, GW = g.GW, GH = g.GH;
  const unsigned all = (1u << S) - 1u;
  unsigned done = 0u;
  for (int64_t r = 0; done != all; ++r) {
    // ---- visit ring r (the cells at Chebyshev distance r, clipped to the grid). A cell is skipped when every sector
    // its points can belong to is finished, or when it is farther than the best point of each of those sectors.
    const int64_t x0 = cx - r < 0 ? 0 : cx - r, x1 = cx + r >= GW ? GW - 1 : cx + r;
    const int64_t y0 = cy - r < 0 ? 0 : cy - r, y1 = cy + r >= GH ? GH - 1 : cy + r;
    for (int64_t y = y0; y <= y1; ++y) {
      const bool edge_row = y == cy - r || y == cy + r;
      // quadrant bits of the cell's rows: above the pixel's cell dy < 0 (quadrants 2, 3), below dy > 0 (0, 1)
      const unsigned qy = y < cy ? 0xCu : (y > cy ? 0x3u : 0xFu);
      // the cell's distance to the pixel centre along v (0 in the pixel's own row of cells)
      const double ey =
          y < cy ? double(i) - (double((y + 1) * cs) - 0.5) : (y > cy ? double(y * cs) - 0.5 - double(i) : 0.0);
      for (int64_t x = x0; x <= x1; x += (edge_row || x1 == x0) ? 1 : (x1 - x0)) {
        if (!edge_row && x != cx - r && x != cx + r) continue;
        const unsigned qm = qy & (x < cx ? 0xAu : (x > cx ? 0x5u : 0xFu));
        const unsigned sm = densify_sector_mask<S>(qm) & ~done;
        if (sm == 0u) continue;
        const int64_t c = y * GW + x;
        const int64_t p0 = g.cell_start[c], p1 = g.cell_start[c + 1];
        if (p0 == p1) continue;
        if (r > 1) {
          const double ex =
              x < cx ? double(j) - (double((x + 1) * cs) - 0.5) : (x > cx ? double(x * cs) - 0.5 - double(j) : 0.0);
          double bound = 0.0;
#pragma unroll
          for (int s = 0; s < S; ++s)
            if ((sm >> s) & 1u) bound = double(best.d2[s]) > bound ? double(best.d2[s]) : bound;
          if ((ex * ex + ey * ey) * (1.0 - 1e-6) > bound) continue;
        }
        densify_scan<T, S>(g, p0, p1, qj, qi, best);
      }
    }
    // ---- which sectors are finished after this ring
    const bool left_end = cx - r <= 0, right_end = cx + r >= GW - 1, top_end = cy - r <= 0,
               bottom_end = cy + r >= GH - 1;
    // distances from the pixel centre to the block's edges (cell edges at multiples of cs, minus 0.5)
    const double dl = double(j) - double((cx - r) * cs) + 0.5, dr = double((cx + r + 1) * cs) - 0.5 - double(j);
    const double dt = double(i) - double((cy - r) * cs) + 0.5, db = double((cy + r + 1) * cs) - 0.5 - double(i);
    const int64_t bx0 = left_end ? 0 : cx - r, bx1 = right_end ? GW - 1 : cx + r;
    const int64_t by0 = top_end ? 0 : cy - r, by1 = bottom_end ? GH - 1 : cy + r;
#pragma unroll
    for (int s = 0; s < S; ++s) {
      if (done & (1u << s)) continue;
      // the quadrants this sector's points can lie in
      const int q_lo = S == 1 ? 0 : (S == 4 ? s : s >> 1), q_hi = S == 1 ? 3 : q_lo;
      bool finished = true;
      for (int q = q_lo; q <= q_hi && finished; ++q) {
        const bool xneg = q & 1, yneg = q & 2;
        const bool x_end = xneg ? left_end : right_end, y_end = yneg ? top_end : bottom_end;
        if (x_end && y_end) continue;  // the block covers the whole quadrant
        // points of the quadrant's cells outside the block
        const int64_t qx0 = xneg ? 0 : cx, qx1 = xneg ? cx : GW - 1, qy0 = yneg ? 0 : cy, qy1 = yneg ? cy : GH - 1;
        const int64_t in_block = densify_rect_count(g, qx0 > bx0 ? qx0 : bx0, qx1 < bx1 ? qx1 : bx1,
                                                    qy0 > by0 ? qy0 : by0, qy1 < by1 ? qy1 : by1);
        if (densify_rect_count(g, qx0, qx1, qy0, qy1) == in_block) continue;
        // a point of the quadrant outside the block lies beyond one of its two far edges
        const double ex = x_end ? INFINITY : (xneg ? dl : dr), ey = y_end ? INFINITY : (yneg ? dt : db);
        const double lb = ex < ey ? ex : ey;
        // strict, with a relative margin above the rounding of a computed d2 (a few ulp of float)
        finished = double(best.d2[s]) < lb * lb * (1.0 - 1e-6);
      }
      if (finished) done |= 1u << s;
    }
  }
  // ---- the weighted mean, in sector order
  T dmin = inf;
#pragma unroll
  for (int s = 0; s < S; ++s) dmin = best.d2[s] < dmin ? best.d2[s] : dmin;
  if (!(dmin < inf)) {
    *dense = T(0);
    *distance = inf;
    return;
  }
  const T eps = T(kDensifyEps);
  const T top = pf_add(dmin, eps);
  const T half_power = power * T(0.5);
  T num = T(0), den = T(0);
#pragma unroll
  for (int s = 0; s < S; ++s) {
    if (!(best.d2[s] < inf)) continue;
    const T ratio = top / pf_add(best.d2[s], eps);
    T w;
    if (power == T(2)) {
      w = ratio;
    } else {
#if defined(__CUDA_ARCH__)
      w = pow(ratio, half_power);
#else
      w = std::pow(ratio, half_power);
#endif
    }
    num = pf_add(num, pf_mul(w, best.z[s]));
    den = pf_add(den, w);
  }
  *dense = num / den;
#if defined(__CUDA_ARCH__)
  *distance = sqrt(dmin);
#else
  *distance = std::sqrt(dmin);
#endif
}

}  // namespace pointfusion
