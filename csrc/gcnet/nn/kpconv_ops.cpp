#include "gcnet/nn/kpconv_ops.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

namespace gcnet {

namespace {

void check_indices(const int64_t* neighbors, size_t rows, size_t k, size_t n, int num_threads) {
  const size_t total = rows * k;
  bool bad = false;
#pragma omp parallel for num_threads(num_threads) reduction(|| : bad) schedule(static)
  for (size_t i = 0; i < total; ++i) bad = bad || neighbors[i] < 0 || static_cast<size_t>(neighbors[i]) > n;
  if (bad) throw std::invalid_argument("neighbors holds an index outside [0, N] (N = the padding sentinel)");
}

}  // namespace

void kernel_influence(const float* queries, size_t m, const float* supports, size_t n, const int64_t* neighbors,
                      size_t k, const float* kernel_points, size_t p, float sigma, float eps, float* out,
                      int num_threads) {
  if (!(sigma > 0)) throw std::invalid_argument("sigma must be > 0");
  if (!(eps >= 0)) throw std::invalid_argument("eps must be >= 0");
  check_indices(neighbors, m, k, n, num_threads);
  const float inv_sigma = 1.0f / sigma;
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (size_t i = 0; i < m; ++i) {
    const float qx = queries[3 * i], qy = queries[3 * i + 1], qz = queries[3 * i + 2];
    float* row = out + i * p * k;
    for (size_t j = 0; j < k; ++j) {
      const int64_t s = neighbors[i * k + j];
      if (static_cast<size_t>(s) == n) {
        for (size_t q = 0; q < p; ++q) row[q * k + j] = 0.0f;
        continue;
      }
      const float dx = supports[3 * s] - qx, dy = supports[3 * s + 1] - qy, dz = supports[3 * s + 2] - qz;
      for (size_t q = 0; q < p; ++q) {
        const float ex = dx - kernel_points[3 * q], ey = dy - kernel_points[3 * q + 1],
                    ez = dz - kernel_points[3 * q + 2];
        row[q * k + j] = std::max(0.0f, 1.0f - std::sqrt((ex * ex + ey * ey + ez * ez) + eps) * inv_sigma);
      }
    }
  }
}

void kernel_aggregate(const float* features, size_t n, size_t c, const int64_t* neighbors, size_t m, size_t k,
                      const float* weights, size_t p, float* out, int num_threads) {
  check_indices(neighbors, m, k, n, num_threads);
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (size_t i = 0; i < m; ++i) {
    float* acc = out + i * p * c;
    std::fill(acc, acc + p * c, 0.0f);
    const float* w = weights + i * p * k;
    for (size_t j = 0; j < k; ++j) {
      const int64_t s = neighbors[i * k + j];
      if (static_cast<size_t>(s) == n) continue;
      const float* f = features + static_cast<size_t>(s) * c;
      // A neighbour sits within sigma of a few kernel points only: most weights are zero.
      for (size_t q = 0; q < p; ++q) {
        const float wq = w[q * k + j];
        if (wq == 0.0f) continue;
        float* a = acc + q * c;
#pragma omp simd
        for (size_t ch = 0; ch < c; ++ch) a[ch] += wq * f[ch];
      }
    }
  }
}

void neighbor_max(const float* features, size_t n, size_t c, const int64_t* neighbors, size_t m, size_t k, float* out,
                  int num_threads) {
  check_indices(neighbors, m, k, n, num_threads);
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (size_t i = 0; i < m; ++i) {
    float* o = out + i * c;
    bool any = false;
    for (size_t j = 0; j < k; ++j) {
      const int64_t s = neighbors[i * k + j];
      if (static_cast<size_t>(s) == n) continue;
      const float* f = features + static_cast<size_t>(s) * c;
      if (!any) {
        std::copy(f, f + c, o);
        any = true;
        continue;
      }
#pragma omp simd
      for (size_t ch = 0; ch < c; ++ch) o[ch] = std::max(o[ch], f[ch]);
    }
    if (!any) std::fill(o, o + c, 0.0f);
  }
}

}  // namespace gcnet
