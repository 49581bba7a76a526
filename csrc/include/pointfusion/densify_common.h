// Dense fill maths shared by the CPU kernel (densify_cpu.cpp) and the CUDA kernels (densify_kernel.cu): the point
// validity rule, the uniform bucket grid and the exact per-pixel search, so both backends compute the same fill
// (spec: pointfusion.reference.densify, docs/ops_densify.md).
//
// Pixel (i, j) (row i, column j) has its centre q = (u, v) = (j, i). For a valid point p (every product, sum and
// quotient rounded on its own, never fused):
//   distance:  dx = u_p - j, dy = v_p - i, d2 = dx * dx + dy * dy (to the pixel centre itself);
//   sector:    around the sector origin o = (j + kDensifyOriginU, i + kDensifyOriginV), a fixed generic sub-pixel
//              offset (exact in float), so that points on the pixel grid (integer or half-integer coordinates, up
//              to float noise) never sit on a sector boundary: sx = u_p - oj, sy = v_p - oi; 1 sector: 0;
//              4: (sx < 0) + 2 (sy < 0); 8: 2 * quadrant + (|sx| < |sy|).
// Per sector s with nearest squared distance d1_s (the smallest d2 of its points), the sector's depth is the
// band-weighted mean  z_s = sum_p g_p z_p / sum_p g_p  over the sector's points, with
//   g_p = clamp(1 - (d2_p - d1_s) / (kDensifyBandTau * d1_s + kDensifyBandDelta), 0, 1):
// the nearest (g = 1) and, blended in continuously, the points whose d2 lies within 6.25% + 1/16 px^2 of the
// nearest's (~3% in distance), so the fill does not jump where two points swap places as a sector's nearest (e.g.
// at the exact distance ties of points on the integer pixel grid; an exact tie gives the mean). The fill is
//   dense = sum_s w_s z_s / sum_s w_s,  w_s = ((d2_min + 1e-12) / (d1_s + 1e-12))^(power / 2)
// (the spec's (d1_s + 1e-12)^(-power / 2) divided by that of the nearest point: the same ratio, but it cannot
// overflow for a large power), summed in sector order; distance = sqrt(d2_min).
//
// The grid: square cells of cs x cs pixels (cs an integer, so cell edges sit on pixel edges, half-integers, and
// every pixel centre is >= 0.5 px away from its cell's edges); cell (gx, gy) holds the valid points with
// floor((u + 0.5) / cs) = gx and floor((v + 0.5) / cs) = gy (computed in double: exact for the coordinates of any
// grid a pixel index can address). The sector origin is less than 0.5 px from the pixel centre, so a cell left of
// (above) the pixel's own column (row) of cells holds only points with sx < 0 (sy < 0) and one right of (below) it
// only points with sx > 0 (sy > 0): the quadrant pruning of cells uses the same origin as the points' sectors.
//
// The search: rings of cells around the pixel's cell (ring r: Chebyshev distance r). Pass 1 keeps per sector the
// two nearest points (d1, z1), (d2, z2) (a tie with the nearest counts: d2 == d1) and stops for a sector once no
// unvisited point can be closer than `need` = min(third smallest d2, band limit of d1) (beyond the band limit g = 0),
// the block has reached the grid's edges on the sector's sides, or the grid's count table says the sector's quadrant
// holds no further point outside the block. A sector is then its nearest's depth, or the blend of its two nearest
// when the second is in the band; only when a third point lies below the band limit (rare) pass 2 walks the rings
// again and sums the band of that sector over all its points. No point index is needed: every tie is blended
// symmetrically.
#pragma once

#include <cmath>
#include <cstdint>

#include "pointfusion/common.h"
#include "pointfusion/projection_common.h"  // pf_add, pf_mul, pf_isfinite

// The search's pieces are inlined into the pixel kernel on the GPU (a call would put the per-sector state in local
// memory).
#if defined(__CUDACC__)
#define PF_DENSIFY_INLINE __forceinline__
#else
#define PF_DENSIFY_INLINE inline
#endif

namespace pointfusion {

// The weight floor of the spec: (d2 + kDensifyEps), so a point on a pixel centre reproduces its depth.
constexpr double kDensifyEps = 1e-12;
// The sector origin's offset from the pixel centre, in pixels. Powers of two, so q + offset is exact in float for
// every pixel index below 2^17; different in u and v, so that the octants' diagonals move off the grid too.
constexpr double kDensifyOriginU = 0.015625;   // 2^-6
constexpr double kDensifyOriginV = 0.0078125;  // 2^-7
// The band of a sector's blend, in squared pixels: width = kDensifyBandTau * d1 + kDensifyBandDelta. Powers of two
// (the same value in float and double); chosen by measurement (docs/ops_densify.md).
constexpr double kDensifyBandTau = 0.0625;    // 2^-4: ~3% in distance
constexpr double kDensifyBandDelta = 0.0625;  // 2^-4 px^2: the band close to a point (d1 -> 0)
// Relative margins of the search bounds over the rounding of a computed d2 and of the band limit (a few ulp of float).
constexpr double kDensifyMargin = 1e-6;
constexpr double kDensifyBandMargin = 1e-5;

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

// The band weight g of a point at squared distance d2 >= d1 in a sector whose nearest is at d1: the spec's
// clamp(1 - (d2 - d1) / width, 0, 1). When d2 - d1 >= width (almost always) the quotient is >= 1 after rounding
// too, so g = 0 without the division.
template <typename T>
PF_HOST_DEVICE inline T densify_band_weight(T d2, T d1) {
  const T width = pf_add(pf_mul(T(kDensifyBandTau), d1), T(kDensifyBandDelta));
  const T x = pf_add(d2, -d1);
  if (!(x < width)) return T(0);  // also d2 = inf
  const T g = pf_add(T(1), -(x / width));
  return g > T(0) ? (g < T(1) ? g : T(1)) : T(0);
}

// A squared distance beyond which every point of a sector with nearest d1 has g = 0 (d1 = inf: inf): the band's end
// (1 + tau) d1 + delta, raised by kDensifyBandMargin over the rounding of d2 and of this bound.
template <typename T>
PF_HOST_DEVICE inline T densify_band_limit(T d1) {
  return pf_mul(pf_add(pf_mul(d1, T(1.0 + kDensifyBandTau)), T(kDensifyBandDelta)), T(1.0 + kDensifyBandMargin));
}

// One cloud's grid, read by densify_pixel. Points are sorted by cell (row-major cells), in global arrays;
// cell_start holds global offsets into them.
template <typename T>
struct DensifyGrid {
  const T* u;                 // [points] sorted by cell
  const T* v;
  const T* z;
  const int64_t* cell_start;  // [GH * GW + 1]: the points of cell c are [cell_start[c], cell_start[c + 1])
  const int64_t* counts;      // [(GH + 1) * (GW + 1)]: counts[(y) * (GW + 1) + x] = points in cells < x, < y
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

// Per-sector state of one pixel, S = 1, 4 or 8. Pass 1: the two nearest points (d1, z1), (d2, z2) and need =
// min(third smallest d2, densify_band_limit(d1)), the squared distance the search must reach (a point at d2 >= need
// cannot change the sector's depth); bit s of second / third: the sector's second / third point lies below the band
// limit. After pass 1, z1 / z2 hold the sums of g z and of g of the sectors whose bit in `sums` is set (pass 2 adds
// to them for the sectors it sums).
template <typename T, int S>
struct DensifyBest {
  T d1[S];
  T z1[S];
  T d2[S];
  T z2[S];
  T need[S];
  unsigned second, third, sums;
};

// Sector mask (bit s = sector s) of the points of the quadrants in qmask (bit q = quadrant q = (sx<0)+2(sy<0)).
template <int S>
PF_HOST_DEVICE inline unsigned densify_sector_mask(unsigned qmask) {
  if (S == 1) return qmask != 0u ? 1u : 0u;
  if (S == 4) return qmask;
  unsigned m = 0u;
  for (int q = 0; q < 4; ++q)
    if (qmask & (1u << q)) m |= 3u << (2 * q);
  return m;
}

// The sector of a point at (u, v) around the sector origin (oj, oi). sx < 0 iff u < oj exactly (the sign of a
// rounded difference is exact), so the quadrant needs no subtraction; the octants compare the rounded |sx|, |sy|.
template <typename T, int S>
PF_HOST_DEVICE inline int densify_sector(T u, T v, T oj, T oi) {
  if (S == 1) return 0;
  int sec = int(u < oj) + 2 * int(v < oi);
  if (S == 8) {
    const T sx = pf_add(u, -oj), sy = pf_add(v, -oi);
    const T ax = sx < T(0) ? -sx : sx, ay = sy < T(0) ? -sy : sy;
    sec = 2 * sec + int(ax < ay);
  }
  return sec;
}

// Pass 1: keeps a point at squared distance d < need[s] with depth z in the state of sector s.
template <typename T, int S>
PF_HOST_DEVICE PF_DENSIFY_INLINE void densify_insert(DensifyBest<T, S>& best, int s, T d, T z) {
  T third = d;
  if (d < best.d2[s]) {
    third = best.d2[s];
    if (d < best.d1[s]) {
      best.d2[s] = best.d1[s];
      best.z2[s] = best.z1[s];
      best.d1[s] = d;
      best.z1[s] = z;
    } else {
      best.d2[s] = d;
      best.z2[s] = z;
    }
  }
  const T lim = densify_band_limit(best.d1[s]);
  best.need[s] = third < lim ? third : lim;
  const unsigned bit = 1u << s;
  best.second = best.d2[s] < lim ? best.second | bit : best.second & ~bit;
  best.third = third < lim ? best.third | bit : best.third & ~bit;
}

// Pass 1: offers the points [p0, p1) of the grid to the pixel centre (qj, qi) (sector origin (oj, oi)).
template <typename T, int S>
PF_HOST_DEVICE PF_DENSIFY_INLINE void densify_scan(const DensifyGrid<T>& g, int64_t p0, int64_t p1, T qj, T qi, T oj,
                                                   T oi, DensifyBest<T, S>& best) {
  for (int64_t p = p0; p < p1; ++p) {
    const T u = g.u[p], v = g.v[p];
    const T dx = pf_add(u, -qj), dy = pf_add(v, -qi);
    const T d2 = pf_add(pf_mul(dx, dx), pf_mul(dy, dy));
    const int sec = densify_sector<T, S>(u, v, oj, oi);
#if defined(__CUDA_ARCH__)
#pragma unroll
    for (int s = 0; s < S; ++s)  // static indices: the running state stays in registers on the GPU
      if (s == sec && d2 < best.need[s]) densify_insert(best, s, d2, g.z[p]);
#else
    if (d2 < best.need[sec]) densify_insert(best, sec, d2, g.z[p]);  // rare: most points lose on distance alone
#endif
  }
}

// Pass 2: adds the band weights of the points [p0, p1) of the sectors in `mask` (sums of g z in z1, of g in z2).
template <typename T, int S>
PF_HOST_DEVICE PF_DENSIFY_INLINE void densify_band_scan(const DensifyGrid<T>& g, int64_t p0, int64_t p1, T qj, T qi,
                                                        T oj, T oi, unsigned mask, DensifyBest<T, S>& best) {
  for (int64_t p = p0; p < p1; ++p) {
    const T u = g.u[p], v = g.v[p];
    const int sec = densify_sector<T, S>(u, v, oj, oi);
    if (!((mask >> sec) & 1u)) continue;
    const T dx = pf_add(u, -qj), dy = pf_add(v, -qi);
    const T d2 = pf_add(pf_mul(dx, dx), pf_mul(dy, dy));
#pragma unroll
    for (int s = 0; s < S; ++s) {
      if (s == sec) {
        const T w = densify_band_weight(d2, best.d1[s]);
        if (w > T(0)) {
          best.z1[s] = pf_add(best.z1[s], pf_mul(w, g.z[p]));
          best.z2[s] = pf_add(best.z2[s], w);
        }
      }
    }
  }
}

// One pass of the ring search over the sectors in `todo` (the others count as finished): pass 1 (kBand false)
// until each sector's need is reached, pass 2 (kBand true) until each sector's band limit is reached.
template <typename T, int S, bool kBand>
PF_HOST_DEVICE PF_DENSIFY_INLINE void densify_walk(const DensifyGrid<T>& g, int64_t i, int64_t j, unsigned todo,
                                                   DensifyBest<T, S>& best) {
  const T qj = T(j), qi = T(i);
  const T oj = pf_add(qj, T(kDensifyOriginU)), oi = pf_add(qi, T(kDensifyOriginV));
  const int64_t cs = g.cs, cx = j / cs, cy = i / cs, GW = g.GW, GH = g.GH;
  const unsigned all = (1u << S) - 1u;
  unsigned done = all & ~todo;
  for (int64_t r = 0; done != all; ++r) {
    // ---- visit ring r (the cells at Chebyshev distance r, clipped to the grid). A cell is skipped when every sector
    // its points can belong to is finished, or when it is farther than each of those sectors needs.
    const int64_t x0 = cx - r < 0 ? 0 : cx - r, x1 = cx + r >= GW ? GW - 1 : cx + r;
    const int64_t y0 = cy - r < 0 ? 0 : cy - r, y1 = cy + r >= GH ? GH - 1 : cy + r;
    for (int64_t y = y0; y <= y1; ++y) {
      const bool edge_row = y == cy - r || y == cy + r;
      // quadrant bits of the cell's rows: above the pixel's cell sy < 0 (quadrants 2, 3), below sy > 0 (0, 1)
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
        if (kBand || r > 1) {
          const double ex =
              x < cx ? double(j) - (double((x + 1) * cs) - 0.5) : (x > cx ? double(x * cs) - 0.5 - double(j) : 0.0);
          T bound = T(0);
#pragma unroll
          for (int s = 0; s < S; ++s) {
            if ((sm >> s) & 1u) {
              const T need = kBand ? densify_band_limit(best.d1[s]) : best.need[s];
              bound = need > bound ? need : bound;
            }
          }
          if ((ex * ex + ey * ey) * (1.0 - kDensifyMargin) > double(bound)) continue;
        }
        if (kBand) {
          densify_band_scan<T, S>(g, p0, p1, qj, qi, oj, oi, sm, best);
        } else {
          densify_scan<T, S>(g, p0, p1, qj, qi, oj, oi, best);
        }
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
      const double need = double(kBand ? densify_band_limit(best.d1[s]) : best.need[s]);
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
        // strict, with a relative margin above the rounding of a computed d2
        finished = need < lb * lb * (1.0 - kDensifyMargin);
      }
      if (finished) done |= 1u << s;
    }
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
    best.d1[s] = inf;
    best.z1[s] = T(0);
    best.d2[s] = inf;
    best.z2[s] = T(0);
    best.need[s] = inf;
  }
  best.second = best.third = best.sums = 0u;
  densify_walk<T, S, false>(g, i, j, (1u << S) - 1u, best);
  // ---- each sector's depth: its nearest's, the blend of its two nearest (the second below the band limit: the band
  // sums over these two, in this order), or (a third point below the band limit: rare) the band sums of pass 2
  T dmin = inf;
  const unsigned band = best.third;
#pragma unroll
  for (int s = 0; s < S; ++s) {
    dmin = best.d1[s] < dmin ? best.d1[s] : dmin;
    if ((band >> s) & 1u) {
      best.z1[s] = T(0);
      best.z2[s] = T(0);
    } else if ((best.second >> s) & 1u) {
      const T w2 = densify_band_weight(best.d2[s], best.d1[s]);
      if (w2 > T(0)) {  // 1 z1 + w2 z2 and 1 + w2
        best.z1[s] = pf_add(best.z1[s], pf_mul(w2, best.z2[s]));
        best.z2[s] = pf_add(T(1), w2);
        best.sums |= 1u << s;
      }
    }
  }
  if (!(dmin < inf)) {
    *dense = T(0);
    *distance = inf;
    return;
  }
  if (band != 0u) {
    densify_walk<T, S, true>(g, i, j, band, best);
    best.sums |= band;
  }
  // ---- the weighted mean, in sector order
  const T eps = T(kDensifyEps);
  const T top = pf_add(dmin, eps);
  const T half_power = power * T(0.5);
  T num = T(0), den = T(0);
#pragma unroll
  for (int s = 0; s < S; ++s) {
    if (!(best.d1[s] < inf)) continue;
    const T zs = ((best.sums >> s) & 1u) ? best.z1[s] / best.z2[s] : best.z1[s];
    const T ratio = top / pf_add(best.d1[s], eps);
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
    num = pf_add(num, pf_mul(w, zs));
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
