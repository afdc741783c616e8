#pragma once
// The Darboux-frame pair features of FPFH (Rusu et al. 2009, as Open3D computes them), binned:
// the arithmetic fpfh.cpp runs on every pair of neighbours, in a portable loop and, on AVX2
// targets, eight pairs at a time with the same IEEE operations in the same order (the build
// turns off contraction into FMA), so the two give the same bins.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace gcnet {
namespace pair_features {

constexpr int kBins = 11;  // per angle
constexpr float kPi = 3.14159265358979323846f;

// atan2 to about 1e-5 rad (a bin is 0.57 rad wide), several times faster than libm's:
// reduce to atan on [0, 1], approximate it by an odd minimax polynomial, undo the reduction.
// simd::fast_atan2 is the same arithmetic eight lanes at a time.
inline float fast_atan2(float y, float x) {
  const float ax = std::fabs(x), ay = std::fabs(y);
  const float hi = std::max(ax, ay), lo = std::min(ax, ay);
  const float a = hi > 0 ? lo / hi : 0.0f, s = a * a;
  float r =
      ((((-0.0117212f * s + 0.05265332f) * s - 0.11643287f) * s + 0.19354346f) * s - 0.33262347f) * s + 0.99997726f;
  r *= a;
  r = ay > ax ? 1.57079637f - r : r;
  r = x < 0 ? 3.14159274f - r : r;
  return y < 0 ? -r : r;
}

#if defined(__AVX2__)
// pair_feature_bins for 8 neighbours at once, written out in AVX2 because GCC leaves the
// portable loop scalar (with trapping math on it will not if-convert the arithmetic that its
// own partial redundancy elimination sinks under the selects). The same IEEE operations in the
// same order (the build turns off contraction into FMA), so every bin equals the scalar one's:
// where a select's inputs differ (NaN in a degenerate pair) the result is selected away.
namespace simd {
inline __m256 abs(__m256 v) { return _mm256_andnot_ps(_mm256_set1_ps(-0.0f), v); }
inline __m256 neg(__m256 v) { return _mm256_xor_ps(v, _mm256_set1_ps(-0.0f)); }
// mask ? a : b
inline __m256 select(__m256 mask, __m256 a, __m256 b) { return _mm256_blendv_ps(b, a, mask); }
inline __m256 dot(__m256 ax, __m256 ay, __m256 az, __m256 bx, __m256 by, __m256 bz) {
  return _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(ax, bx), _mm256_mul_ps(ay, by)), _mm256_mul_ps(az, bz));
}
// a * b - c * d
inline __m256 cross_term(__m256 a, __m256 b, __m256 c, __m256 d) {
  return _mm256_sub_ps(_mm256_mul_ps(a, b), _mm256_mul_ps(c, d));
}
inline __m256 fast_atan2(__m256 y, __m256 x) {
  const __m256 zero = _mm256_setzero_ps();
  const __m256 ax = abs(x), ay = abs(y);
  const __m256 hi = _mm256_max_ps(ax, ay), lo = _mm256_min_ps(ax, ay);
  // hi == 0 means lo == 0: 0 / 1 is the scalar version's 0.
  const __m256 a = _mm256_div_ps(lo, select(_mm256_cmp_ps(hi, zero, _CMP_GT_OQ), hi, _mm256_set1_ps(1.0f)));
  const __m256 s = _mm256_mul_ps(a, a);
  __m256 r = _mm256_mul_ps(_mm256_set1_ps(-0.0117212f), s);
  r = _mm256_mul_ps(_mm256_add_ps(r, _mm256_set1_ps(0.05265332f)), s);
  r = _mm256_mul_ps(_mm256_sub_ps(r, _mm256_set1_ps(0.11643287f)), s);
  r = _mm256_mul_ps(_mm256_add_ps(r, _mm256_set1_ps(0.19354346f)), s);
  r = _mm256_mul_ps(_mm256_sub_ps(r, _mm256_set1_ps(0.33262347f)), s);
  r = _mm256_add_ps(r, _mm256_set1_ps(0.99997726f));
  r = _mm256_mul_ps(r, a);
  r = select(_mm256_cmp_ps(ay, ax, _CMP_GT_OQ), _mm256_sub_ps(_mm256_set1_ps(1.57079637f), r), r);
  r = select(_mm256_cmp_ps(x, zero, _CMP_LT_OQ), _mm256_sub_ps(_mm256_set1_ps(3.14159274f), r), r);
  return select(_mm256_cmp_ps(y, zero, _CMP_LT_OQ), neg(r), r);
}
// min(kBins - 1, max(0, trunc(v))) + offset
inline __m256i bin(__m256 v, int32_t offset) {
  const __m256i b =
      _mm256_min_epi32(_mm256_set1_epi32(kBins - 1), _mm256_max_epi32(_mm256_setzero_si256(), _mm256_cvttps_epi32(v)));
  return _mm256_add_epi32(b, _mm256_set1_epi32(offset));
}
}  // namespace simd

// The first count / 8 * 8 neighbours of pair_feature_bins; returns how many it did.
inline size_t pair_feature_bins_avx2(const float* p1, const float* n1, const float* x, const float* y, const float* z,
                                     const float* nx, const float* ny, const float* nz, size_t count,
                                     int32_t* theta_bin, int32_t* alpha_bin, int32_t* phi_bin, int32_t* tie) {
  using namespace simd;
  const __m256 px = _mm256_set1_ps(p1[0]), py = _mm256_set1_ps(p1[1]), pz = _mm256_set1_ps(p1[2]);
  const __m256 mx = _mm256_set1_ps(n1[0]), my = _mm256_set1_ps(n1[1]), mz = _mm256_set1_ps(n1[2]);
  const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f), bins = _mm256_set1_ps(static_cast<float>(kBins));
  size_t j = 0;
  for (; j + 8 <= count; j += 8) {
    const __m256 qnx = _mm256_loadu_ps(nx + j), qny = _mm256_loadu_ps(ny + j), qnz = _mm256_loadu_ps(nz + j);
    __m256 dx = _mm256_sub_ps(_mm256_loadu_ps(x + j), px);
    __m256 dy = _mm256_sub_ps(_mm256_loadu_ps(y + j), py);
    __m256 dz = _mm256_sub_ps(_mm256_loadu_ps(z + j), pz);
    const __m256 d = _mm256_sqrt_ps(dot(dx, dy, dz, dx, dy, dz));
    const __m256 a1 = _mm256_div_ps(dot(mx, my, mz, dx, dy, dz), d);
    const __m256 a2 = _mm256_div_ps(dot(qnx, qny, qnz, dx, dy, dz), d);
    const __m256 swap = _mm256_cmp_ps(abs(a1), abs(a2), _CMP_LT_OQ);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(tie + j),
                        _mm256_castps_si256(_mm256_cmp_ps(abs(a1), abs(a2), _CMP_EQ_OQ)));
    const __m256 ux = select(swap, qnx, mx), uy = select(swap, qny, my), uz = select(swap, qnz, mz);
    const __m256 ox = select(swap, mx, qnx), oy = select(swap, my, qny), oz = select(swap, mz, qnz);
    dx = select(swap, neg(dx), dx);
    dy = select(swap, neg(dy), dy);
    dz = select(swap, neg(dz), dz);
    const __m256 phi = select(swap, neg(a2), a1);
    __m256 vx = cross_term(dy, uz, dz, uy), vy = cross_term(dz, ux, dx, uz), vz = cross_term(dx, uy, dy, ux);
    const __m256 vn = _mm256_sqrt_ps(dot(vx, vy, vz, vx, vy, vz));
    vx = _mm256_div_ps(vx, vn);
    vy = _mm256_div_ps(vy, vn);
    vz = _mm256_div_ps(vz, vn);
    const __m256 wx = cross_term(uy, vz, uz, vy), wy = cross_term(uz, vx, ux, vz), wz = cross_term(ux, vy, uy, vx);
    const __m256 valid = _mm256_and_ps(_mm256_cmp_ps(d, zero, _CMP_GT_OQ), _mm256_cmp_ps(vn, zero, _CMP_GT_OQ));
    const __m256 alpha = _mm256_and_ps(valid, dot(vx, vy, vz, ox, oy, oz));
    const __m256 theta = _mm256_and_ps(valid, fast_atan2(dot(wx, wy, wz, ox, oy, oz), dot(ux, uy, uz, ox, oy, oz)));
    const __m256 phi_v = _mm256_and_ps(valid, phi);
    const __m256 s0 =
        _mm256_div_ps(_mm256_mul_ps(bins, _mm256_add_ps(theta, _mm256_set1_ps(kPi))), _mm256_set1_ps(2 * kPi));
    const __m256 half = _mm256_set1_ps(0.5f);
    const __m256 s1 = _mm256_mul_ps(_mm256_mul_ps(bins, _mm256_add_ps(alpha, one)), half);
    const __m256 s2 = _mm256_mul_ps(_mm256_mul_ps(bins, _mm256_add_ps(phi_v, one)), half);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(theta_bin + j), bin(s0, 0));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(alpha_bin + j), bin(s1, kBins));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(phi_bin + j), bin(s2, 2 * kBins));
  }
  return j;
}
#endif

// pair_feature_bins for neighbours first..count-1, one at a time (the portable form).
inline void pair_feature_bins_scalar(const float* p1, const float* n1, const float* __restrict x,
                                     const float* __restrict y, const float* __restrict z, const float* __restrict nx,
                                     const float* __restrict ny, const float* __restrict nz, size_t first, size_t count,
                                     int32_t* __restrict theta_bin, int32_t* __restrict alpha_bin,
                                     int32_t* __restrict phi_bin, int32_t* __restrict tie) {
  for (size_t j = first; j < count; ++j) {
    float dx = x[j] - p1[0], dy = y[j] - p1[1], dz = z[j] - p1[2];
    const float d = std::sqrt(dx * dx + dy * dy + dz * dz);
    const float a1 = (n1[0] * dx + n1[1] * dy + n1[2] * dz) / d;
    const float a2 = (nx[j] * dx + ny[j] * dy + nz[j] * dz) / d;
    // Frame on the neighbour when its normal is closer to the joining line (seen from it).
    const bool swap = std::fabs(a1) < std::fabs(a2);
    tie[j] = std::fabs(a1) == std::fabs(a2) ? -1 : 0;
    const float ux = swap ? nx[j] : n1[0], uy = swap ? ny[j] : n1[1], uz = swap ? nz[j] : n1[2];
    const float ox = swap ? n1[0] : nx[j], oy = swap ? n1[1] : ny[j], oz = swap ? n1[2] : nz[j];
    dx = swap ? -dx : dx;
    dy = swap ? -dy : dy;
    dz = swap ? -dz : dz;
    const float phi = swap ? -a2 : a1;
    float vx = dy * uz - dz * uy, vy = dz * ux - dx * uz, vz = dx * uy - dy * ux;
    const float vn = std::sqrt(vx * vx + vy * vy + vz * vz);
    vx /= vn;
    vy /= vn;
    vz /= vn;
    const float wx = uy * vz - uz * vy, wy = uz * vx - ux * vz, wz = ux * vy - uy * vx;
    const bool valid = d > 0 && vn > 0;  // else the divisions above made NaNs or infinities
    const float alpha = valid ? vx * ox + vy * oy + vz * oz : 0.0f;
    const float theta = valid ? fast_atan2(wx * ox + wy * oy + wz * oz, ux * ox + uy * oy + uz * oz) : 0.0f;
    const float phi_v = valid ? phi : 0.0f;
    // The scaled values are >= 0 up to rounding, where truncation is floor (and cheaper);
    // anything that rounds below zero lands in bin 0 either way.
    const float s0 = kBins * (theta + kPi) / (2 * kPi), s1 = kBins * (alpha + 1) * 0.5f,
                s2 = kBins * (phi_v + 1) * 0.5f;
    theta_bin[j] = std::min(kBins - 1, std::max(0, static_cast<int32_t>(s0)));
    alpha_bin[j] = kBins + std::min(kBins - 1, std::max(0, static_cast<int32_t>(s1)));
    phi_bin[j] = 2 * kBins + std::min(kBins - 1, std::max(0, static_cast<int32_t>(s2)));
  }
}

// The three angle bins of the Darboux-frame pair features of (p1, n1) with each of `count`
// neighbours (positions x/y/z, normals nx/ny/nz, structure of arrays), as indices into the 33
// bins: theta[j] in [0, 11), alpha[j] in [11, 22), phi[j] in [22, 33). The frame sits on
// whichever point's normal makes the smaller angle with the line joining them. A degenerate
// pair (coincident points, or a normal along the joining line) gets the zero feature.
// tie[j]: -1 where both normals make the same angle with the line (the frame stays on p1, so
// described from the neighbour the pair's feature may differ), else 0.
inline void pair_feature_bins(const float* p1, const float* n1, const float* x, const float* y, const float* z,
                              const float* nx, const float* ny, const float* nz, size_t count, int32_t* theta_bin,
                              int32_t* alpha_bin, int32_t* phi_bin, int32_t* tie) {
  size_t first = 0;
#if defined(__AVX2__)
  first = pair_feature_bins_avx2(p1, n1, x, y, z, nx, ny, nz, count, theta_bin, alpha_bin, phi_bin, tie);
#endif
  pair_feature_bins_scalar(p1, n1, x, y, z, nx, ny, nz, first, count, theta_bin, alpha_bin, phi_bin, tie);
}

}  // namespace pair_features
}  // namespace gcnet
