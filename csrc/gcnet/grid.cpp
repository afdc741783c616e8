#include "gcnet/grid.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "gcnet/errors.hpp"
#include "gcnet/radix_sort.hpp"
#include "gcnet/stacked_cloud.hpp"

namespace gcnet {
namespace {

// Voxel coordinates must fit comfortably in int64 and the flattened key in uint64.
constexpr double kMaxVoxelCoordinate = 4.0e18;

}  // namespace

template <class T>
GridResult grid_subsample(const T* points, const std::vector<int64_t>& offsets, double voxel_size,
                          const double* features, size_t num_features, int num_threads) {
  require(std::isfinite(voxel_size) && voxel_size > 0, "voxel_size must be a positive finite number");
  const size_t num_clouds = offsets.size() - 1;
  GridResult result;
  result.lengths.assign(num_clouds, 0);

  for (size_t b = 0; b < num_clouds; ++b) {
    const int64_t begin = offsets[b], end = offsets[b + 1];
    const int64_t n = end - begin;
    if (n == 0) continue;
    require(n <= static_cast<int64_t>(std::numeric_limits<uint32_t>::max()),
            "grid_subsample: a cloud may hold at most 2^32 - 1 points");

    const Bounds bounds = bounds_of(points, begin, end, num_threads);
    require(bounds.finite, "points contains NaN or infinite coordinates");
    int64_t lo[3], size[3];
    long double cells = 1;
    for (int d = 0; d < 3; ++d) {
      const double flo = std::floor(bounds.lo[d] / voxel_size), fhi = std::floor(bounds.hi[d] / voxel_size);
      if (!(std::fabs(flo) < kMaxVoxelCoordinate && std::fabs(fhi) < kMaxVoxelCoordinate)) {
        std::ostringstream msg;
        msg << "grid_subsample: voxel_size=" << voxel_size << " is too small for coordinates of magnitude "
            << std::max(std::fabs(bounds.lo[d]), std::fabs(bounds.hi[d])) << " (voxel index overflows int64)";
        throw std::invalid_argument(msg.str());
      }
      lo[d] = static_cast<int64_t>(flo);
      size[d] = static_cast<int64_t>(fhi) - lo[d] + 1;
      cells *= static_cast<long double>(size[d]);
    }
    if (cells > 9.2e18L) {
      std::ostringstream msg;
      msg << "grid_subsample: voxel_size=" << voxel_size << " is too small for cloud " << b << " (a "
          << size[0] << " x " << size[1] << " x " << size[2] << " grid does not fit a 64-bit voxel key)";
      throw std::invalid_argument(msg.str());
    }
    int key_bits = 0;
    while (key_bits < 64 && static_cast<long double>(std::ldexp(1.0L, key_bits)) < cells) ++key_bits;

    std::vector<uint64_t> keys(n);
    std::vector<uint32_t> order(n);
    const uint64_t sx = static_cast<uint64_t>(size[0]), sy = static_cast<uint64_t>(size[1]);
#pragma omp parallel for num_threads(num_threads) schedule(static)
    for (int64_t i = 0; i < n; ++i) {
      const T* p = points + 3 * (begin + i);
      uint64_t cell[3];
      for (int d = 0; d < 3; ++d)
        cell[d] = static_cast<uint64_t>(static_cast<int64_t>(std::floor(static_cast<double>(p[d]) / voxel_size)) - lo[d]);
      keys[i] = cell[0] + sx * (cell[1] + sy * cell[2]);
      order[i] = static_cast<uint32_t>(i);
    }
    radix_sort_pairs(keys, order, key_bits, num_threads);

    std::vector<int64_t> starts;
    starts.reserve(n / 2 + 1);
    for (int64_t i = 0; i < n; ++i)
      if (i == 0 || keys[i] != keys[i - 1]) starts.push_back(i);
    const int64_t m = static_cast<int64_t>(starts.size());
    starts.push_back(n);

    const size_t out_begin = result.points.size() / 3;
    result.points.resize(3 * (out_begin + m));
    result.features.resize(num_features * (out_begin + m));
    double* out_points = result.points.data() + 3 * out_begin;
    double* out_features = result.features.data() + num_features * out_begin;
#pragma omp parallel for num_threads(num_threads) schedule(static)
    for (int64_t v = 0; v < m; ++v) {
      double sum[3] = {0, 0, 0};
      for (int64_t j = starts[v]; j < starts[v + 1]; ++j) {
        const T* p = points + 3 * (begin + order[j]);
        for (int d = 0; d < 3; ++d) sum[d] += static_cast<double>(p[d]);
      }
      const double count = static_cast<double>(starts[v + 1] - starts[v]);
      for (int d = 0; d < 3; ++d) out_points[3 * v + d] = sum[d] / count;
      if (num_features) {
        double* f = out_features + num_features * v;
        std::fill(f, f + num_features, 0.0);
        for (int64_t j = starts[v]; j < starts[v + 1]; ++j) {
          const double* src = features + num_features * (begin + order[j]);
          for (size_t c = 0; c < num_features; ++c) f[c] += src[c];
        }
        for (size_t c = 0; c < num_features; ++c) f[c] /= count;
      }
    }
    result.lengths[b] = m;
  }
  return result;
}

template GridResult grid_subsample<float>(const float*, const std::vector<int64_t>&, double, const double*, size_t, int);
template GridResult grid_subsample<double>(const double*, const std::vector<int64_t>&, double, const double*, size_t, int);

}  // namespace gcnet
