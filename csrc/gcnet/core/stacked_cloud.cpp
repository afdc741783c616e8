#include "gcnet/core/stacked_cloud.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <limits>

#include <omp.h>

#include "gcnet/core/errors.hpp"

namespace gcnet {

std::vector<int64_t> offsets_from_lengths(const std::optional<std::vector<int64_t>>& lengths, size_t n,
                                          const std::string& name) {
  std::vector<int64_t> offsets{0};
  if (!lengths) {
    offsets.push_back(static_cast<int64_t>(n));
    return offsets;
  }
  offsets.reserve(lengths->size() + 1);
  for (size_t b = 0; b < lengths->size(); ++b) {
    const int64_t length = (*lengths)[b];
    require(length >= 0,
            name + " must be non-negative, got " + std::to_string(length) + " at position " + std::to_string(b));
    // Checked before adding, so the running sum never exceeds n and cannot wrap around int64.
    require(length <= static_cast<int64_t>(n) - offsets.back(),
            name + " must sum to the number of points (" + std::to_string(n) + "), but its first " +
                std::to_string(b + 1) + " entries already exceed it");
    offsets.push_back(offsets.back() + length);
  }
  require(offsets.back() == static_cast<int64_t>(n), name + " must sum to the number of points (" + std::to_string(n) +
                                                         "), but sums to " + std::to_string(offsets.back()));
  return offsets;
}

namespace {

// Bounds of points [begin, end) in their own type. 16 points (48 values) a step: lane k always
// holds axis k % 3, so the fixed-size lane arrays vectorise and fold into three axes at the
// end. v - v is 0 for a finite v and NaN otherwise, and NaN never wins a comparison, so the
// sums of v - v flag non-finite values without a branch.
template <class T>
Bounds bounds_of_range(const T* __restrict points, int64_t begin, int64_t end) {
  constexpr int kPoints = 16, kLanes = 3 * kPoints;
  T lo[kLanes], hi[kLanes], nonfinite[kLanes];
  for (int k = 0; k < kLanes; ++k) {
    lo[k] = std::numeric_limits<T>::infinity();
    hi[k] = -std::numeric_limits<T>::infinity();
    nonfinite[k] = 0;
  }
  const int64_t blocked_end = begin + (end - begin) / kPoints * kPoints;
  for (int64_t i = begin; i < blocked_end; i += kPoints) {
    const T* p = points + 3 * i;
    for (int k = 0; k < kLanes; ++k) {
      const T v = p[k];
      lo[k] = v < lo[k] ? v : lo[k];
      hi[k] = v > hi[k] ? v : hi[k];
      nonfinite[k] += v - v;
    }
  }
  for (int64_t i = blocked_end; i < end; ++i)
    for (int d = 0; d < 3; ++d) {
      const T v = points[3 * i + d];
      lo[d] = v < lo[d] ? v : lo[d];
      hi[d] = v > hi[d] ? v : hi[d];
      nonfinite[d] += v - v;
    }
  Bounds b;
  b.finite = true;
  for (int d = 0; d < 3; ++d) {
    b.lo[d] = std::numeric_limits<double>::infinity();
    b.hi[d] = -std::numeric_limits<double>::infinity();
  }
  for (int k = 0; k < kLanes; ++k) {
    b.lo[k % 3] = std::min(b.lo[k % 3], static_cast<double>(lo[k]));
    b.hi[k % 3] = std::max(b.hi[k % 3], static_cast<double>(hi[k]));
    b.finite = b.finite && nonfinite[k] == 0;
  }
  return b;
}

}  // namespace

template <class T>
Bounds bounds_of(const T* points, int64_t begin, int64_t end, int num_threads) {
  std::vector<Bounds> parts(std::max(1, num_threads));
  int used = 1;
#pragma omp parallel num_threads(num_threads)
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    const int64_t n = end - begin;
    parts[t] = bounds_of_range(points, begin + n * t / nt, begin + n * (t + 1) / nt);
#pragma omp single
    used = nt;
  }
  Bounds b = parts[0];
  for (int t = 1; t < used; ++t) {
    for (int d = 0; d < 3; ++d) {
      b.lo[d] = std::min(b.lo[d], parts[t].lo[d]);
      b.hi[d] = std::max(b.hi[d], parts[t].hi[d]);
    }
    b.finite = b.finite && parts[t].finite;
  }
  return b;
}

template Bounds bounds_of<float>(const float*, int64_t, int64_t, int);
template Bounds bounds_of<double>(const double*, int64_t, int64_t, int);

void require_float32_extent(const Bounds& bounds, const double centre[3], const std::string& name) {
  double reach = 0;
  for (int d = 0; d < 3; ++d)
    reach = std::max({reach, std::fabs(bounds.lo[d] - centre[d]), std::fabs(bounds.hi[d] - centre[d])});
  if (reach <= kMaxCoordinate) return;
  char text[96];
  std::snprintf(text, sizeof text, " reach %.3g from the centre of their cloud, beyond the %.0e", reach,
                kMaxCoordinate);
  throw std::invalid_argument(name + ": coordinates" + text +
                              " that the kernels' float32 working precision holds; rescale them (another unit)");
}

template <class T>
StackedCloud make_stacked_cloud(const T* points, std::vector<int64_t> offsets, const std::string& name, int num_threads,
                                const std::vector<Eigen::Vector3d>* centres) {
  StackedCloud cloud;
  cloud.offsets = std::move(offsets);
  const size_t num_clouds = cloud.offsets.size() - 1;
  const size_t n = cloud.size();
  cloud.xyz.resize(3 * n);
  if (centres) {
    require(centres->size() == num_clouds, name + ": batch size does not match the supports' batch size");
    cloud.centres = *centres;
  } else {
    cloud.centres.assign(num_clouds, Eigen::Vector3d::Zero());
  }

  for (size_t b = 0; b < num_clouds; ++b) {
    const int64_t begin = cloud.offsets[b], end = cloud.offsets[b + 1];
    if (begin == end) continue;
    if (!centres) {
      const Bounds box = bounds_of(points, begin, end, num_threads);
      require(box.finite, name + " contains NaN or infinite coordinates");
      for (int d = 0; d < 3; ++d) cloud.centres[b][d] = 0.5 * (box.lo[d] + box.hi[d]);
      require_float32_extent(box, cloud.centres[b].data(), name);
    }
    const Eigen::Vector3d c = cloud.centres[b];
    float* out = cloud.xyz.data();
    // |v - c| <= kMaxCoordinate fails for NaN too: one test covers both, sorted out on failure.
    bool within = true;
#pragma omp parallel for num_threads(num_threads) reduction(&& : within) schedule(static)
    for (int64_t i = begin; i < end; ++i)
      for (int d = 0; d < 3; ++d) {
        const double v = static_cast<double>(points[3 * i + d]);
        within = within && std::fabs(v - c[d]) <= kMaxCoordinate;
        out[3 * i + d] = static_cast<float>(v - c[d]);
      }
    if (!within) {
      const Bounds box = bounds_of(points, begin, end, num_threads);
      require(box.finite, name + " contains NaN or infinite coordinates");
      require_float32_extent(box, c.data(), name);
    }
  }
  return cloud;
}

template StackedCloud make_stacked_cloud<float>(const float*, std::vector<int64_t>, const std::string&, int,
                                                const std::vector<Eigen::Vector3d>*);
template StackedCloud make_stacked_cloud<double>(const double*, std::vector<int64_t>, const std::string&, int,
                                                 const std::vector<Eigen::Vector3d>*);

std::vector<double> absolute_coordinates(const StackedCloud& cloud, int num_threads) {
  std::vector<double> out(cloud.xyz.size());
  for (size_t b = 0; b < cloud.num_clouds(); ++b) {
    const Eigen::Vector3d c = cloud.centres[b];
#pragma omp parallel for num_threads(num_threads) schedule(static)
    for (int64_t i = cloud.offsets[b]; i < cloud.offsets[b + 1]; ++i)
      for (int d = 0; d < 3; ++d) out[3 * i + d] = static_cast<double>(cloud.xyz[3 * i + d]) + c[d];
  }
  return out;
}

}  // namespace gcnet
