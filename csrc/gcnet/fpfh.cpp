#include "gcnet/fpfh.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>

#include "gcnet/errors.hpp"
#include "gcnet/neighbors.hpp"

namespace gcnet {
namespace {

constexpr int kBins = 11;
constexpr int kDims = 3 * kBins;
constexpr float kPi = 3.14159265358979323846f;

struct Neighbor {
  uint32_t index;
  float sq_distance;
};

// Collects every point within the radius, unsorted (the unbounded case needs no order).
class CollectWithinResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  CollectWithinResultSet(std::vector<Neighbor>& out, float max_sq)
      : out_(out), max_sq_(max_sq), worst_(next_float_up(max_sq)) {
    out_.clear();
  }
  size_t size() const { return out_.size(); }
  bool full() const { return true; }
  float worstDist() const { return worst_; }
  bool addPoint(float d, uint32_t index) {
    if (d <= max_sq_) out_.push_back({index, d});
    return true;
  }

 private:
  std::vector<Neighbor>& out_;
  float max_sq_;
  float worst_;
};

// The neighbours of a point within the largest radius; with a cap, the nearest `cap`, sorted.
class NeighborhoodSearch {
 public:
  NeighborhoodSearch(const SearchIndex& index, double radius, size_t cap)
      : index_(index), max_sq_(static_cast<float>(radius * radius)), cap_(cap) {}
  void operator()(const float* query, std::vector<Neighbor>& out) const {
    if (cap_ == 0) {
      CollectWithinResultSet result(out, max_sq_);
      index_.with_cloud(0, [&](const auto& i) { i.search(result, query); });
      return;
    }
    NearestWithinResultSet result(cap_, max_sq_);
    index_.with_cloud(0, [&](const auto& i) { i.search(result, query); });
    result.finish();
    out.resize(result.size());
    for (size_t j = 0; j < result.size(); ++j) out[j] = {result.index(j), result.sq_distance(j)};
  }

 private:
  const SearchIndex& index_;
  float max_sq_;
  size_t cap_;
};

// atan2 to about 1e-5 rad (a bin is 0.57 rad wide), several times faster than libm's:
// reduce to atan on [0, 1], approximate it by an odd minimax polynomial, undo the reduction.
inline float fast_atan2(float y, float x) {
  const float ax = std::fabs(x), ay = std::fabs(y);
  const float hi = std::max(ax, ay), lo = std::min(ax, ay);
  if (hi == 0) return 0.0f;
  const float a = lo / hi, s = a * a;
  float r = ((((-0.0117212f * s + 0.05265332f) * s - 0.11643287f) * s + 0.19354346f) * s - 0.33262347f) * s + 0.99997726f;
  r *= a;
  if (ay > ax) r = 1.57079637f - r;
  if (x < 0) r = 3.14159274f - r;
  return y < 0 ? -r : r;
}

// The three angle bins of the Darboux-frame pair feature of (p1, n1) -> (p2, n2): the frame
// sits on whichever point's normal makes the smaller angle with the line joining them.
void pair_feature_bins(const float* p1, const float* n1, const float* p2, const float* n2, int bins[3]) {
  float dp[3] = {p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]};
  const float d = std::sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]);
  float f[3] = {0, 0, 0};  // (theta, alpha, phi); a degenerate pair keeps the zero feature
  if (d > 0) {
    const float a1 = (n1[0] * dp[0] + n1[1] * dp[1] + n1[2] * dp[2]) / d;
    const float a2 = (n2[0] * dp[0] + n2[1] * dp[1] + n2[2] * dp[2]) / d;
    const float* u = n1;
    const float* other = n2;
    float phi = a1;
    if (std::fabs(a1) < std::fabs(a2)) {
      u = n2;
      other = n1;
      for (float& c : dp) c = -c;
      phi = -a2;
    }
    float v[3] = {dp[1] * u[2] - dp[2] * u[1], dp[2] * u[0] - dp[0] * u[2], dp[0] * u[1] - dp[1] * u[0]};
    const float vn = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (vn > 0) {
      for (float& c : v) c /= vn;
      const float w[3] = {u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]};
      f[1] = v[0] * other[0] + v[1] * other[1] + v[2] * other[2];
      f[0] = fast_atan2(w[0] * other[0] + w[1] * other[1] + w[2] * other[2],
                        u[0] * other[0] + u[1] * other[1] + u[2] * other[2]);
      f[2] = phi;
    }
  }
  const float scaled[3] = {kBins * (f[0] + kPi) / (2 * kPi), kBins * (f[1] + 1) * 0.5f, kBins * (f[2] + 1) * 0.5f};
  // The values are >= 0 up to rounding, where truncation is floor (and cheaper: SSE2 has no
  // floor instruction); anything that rounds below zero lands in bin 0 either way.
  for (int k = 0; k < 3; ++k) bins[k] = std::min(kBins - 1, std::max(0, static_cast<int>(scaled[k])));
}

// How many of the descending radii a neighbour at squared distance `sq` lies within.
size_t levels_reached(const std::vector<float>& radii_sq_desc, float sq) {
  size_t levels = 0;
  while (levels < radii_sq_desc.size() && sq <= radii_sq_desc[levels]) ++levels;
  return levels;
}

}  // namespace

std::vector<std::vector<float>> fpfh(const StackedCloud& cloud, const float* normals,
                                     const std::vector<int64_t>& keypoints, const std::vector<double>& radii,
                                     size_t max_neighbors, int num_threads) {
  require(cloud.num_clouds() == 1, "fpfh works on one cloud at a time");
  require(!radii.empty(), "radii must hold at least one radius");
  for (double r : radii) require(std::isfinite(r) && r > 0, "every radius must be a positive finite number");
  const size_t n = cloud.size();
  for (int64_t k : keypoints)
    require(k >= 0 && static_cast<size_t>(k) < n, "keypoints must index the cloud (0 <= index < N)");
  std::vector<int64_t> keys = keypoints;
  if (keys.empty())
    for (size_t i = 0; i < n; ++i) keys.push_back(static_cast<int64_t>(i));
  const size_t num_keys = keys.size();
  const size_t L = radii.size();
  std::vector<std::vector<float>> out(L, std::vector<float>(num_keys * kDims, 0.0f));
  if (n == 0 || num_keys == 0) return out;

  // Radii in descending order; results are written back in the caller's order.
  std::vector<size_t> order(L);
  for (size_t l = 0; l < L; ++l) order[l] = l;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return radii[a] > radii[b]; });
  std::vector<float> radii_sq(L);
  for (size_t l = 0; l < L; ++l) radii_sq[l] = static_cast<float>(radii[order[l]] * radii[order[l]]);
  const double largest = radii[order[0]];

  const SearchIndex index = build_radius_index(cloud, largest, max_neighbors, num_threads);
  const NeighborhoodSearch search(index, largest, max_neighbors);
  const float* pts = cloud.point(0);

  // Points whose SPFH some keypoint needs: the keypoints and their neighbours. When the
  // keypoints are most of the cloud, finding out costs more than computing them all.
  const bool most = 2 * num_keys >= n;
  std::vector<std::atomic<uint8_t>> needed(n);
  for (auto& flag : needed) flag.store(most ? 1 : 0, std::memory_order_relaxed);
#pragma omp parallel num_threads(num_threads) if (!most)
  {
    std::vector<Neighbor> nbrs;
#pragma omp for schedule(dynamic, 256)
    for (int64_t k = 0; k < static_cast<int64_t>(most ? 0 : num_keys); ++k) {
      search(pts + 3 * keys[k], nbrs);
      needed[keys[k]].store(1, std::memory_order_relaxed);
      for (const Neighbor& nb : nbrs) needed[nb.index].store(1, std::memory_order_relaxed);
    }
  }

  // Simplified point feature histograms, per level, of every needed point. With a cap the
  // nearest max_neighbors of each radius are a prefix of the sorted list of the largest one.
  std::vector<float> spfh(L * n * kDims, 0.0f);
  auto spfh_of = [&](size_t level, size_t point) { return spfh.data() + (level * n + point) * kDims; };
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<Neighbor> nbrs;
    std::vector<size_t> counts(L);
#pragma omp for schedule(dynamic, 256)
    for (int64_t i = 0; i < static_cast<int64_t>(n); ++i) {
      if (!needed[i].load(std::memory_order_relaxed)) continue;
      search(pts + 3 * i, nbrs);
      std::fill(counts.begin(), counts.end(), 0);
      for (const Neighbor& nb : nbrs) {
        if (nb.index == static_cast<uint32_t>(i)) continue;
        const size_t reached = levels_reached(radii_sq, nb.sq_distance);
        if (reached == 0) continue;
        int bins[3];
        pair_feature_bins(pts + 3 * i, normals + 3 * i, pts + 3 * nb.index, normals + 3 * nb.index, bins);
        for (size_t l = 0; l < reached; ++l) {
          float* h = spfh_of(l, static_cast<size_t>(i));
          ++h[bins[0]];
          ++h[kBins + bins[1]];
          ++h[2 * kBins + bins[2]];
          ++counts[l];
        }
      }
      for (size_t l = 0; l < L; ++l) {
        if (counts[l] == 0) continue;
        const float scale = 100.0f / static_cast<float>(counts[l]);
        float* h = spfh_of(l, static_cast<size_t>(i));
        for (int b = 0; b < kDims; ++b) h[b] *= scale;
      }
    }
  }

  // FPFH: each keypoint's own SPFH plus its neighbours' weighted by 1 / squared distance,
  // each of the three sub-histograms of the weighted sum scaled to 100 (as Open3D does).
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<Neighbor> nbrs;
    alignas(32) float acc[kDims];
#pragma omp for schedule(dynamic, 256)
    for (int64_t k = 0; k < static_cast<int64_t>(num_keys); ++k) {
      const size_t i = static_cast<size_t>(keys[k]);
      search(pts + 3 * i, nbrs);
      for (size_t l = 0; l < L; ++l) {
        std::fill(acc, acc + kDims, 0.0f);
        size_t used = 0;
        for (const Neighbor& nb : nbrs) {
          if (nb.index == i || nb.sq_distance > radii_sq[l]) continue;
          ++used;
          if (nb.sq_distance == 0) continue;
          const float* __restrict h = spfh_of(l, nb.index);
          const float w = 1.0f / nb.sq_distance;
          for (int b = 0; b < kDims; ++b) acc[b] += w * h[b];
        }
        if (used == 0) continue;
        float* dst = out[order[l]].data() + static_cast<size_t>(k) * kDims;
        const float* own = spfh_of(l, i);
        for (int part = 0; part < 3; ++part) {
          double sum = 0;
          for (int b = 0; b < kBins; ++b) sum += acc[part * kBins + b];
          const float scale = sum != 0 ? static_cast<float>(100.0 / sum) : 0.0f;
          for (int b = 0; b < kBins; ++b)
            dst[part * kBins + b] = static_cast<float>(acc[part * kBins + b] * scale) + own[part * kBins + b];
        }
      }
    }
  }
  return out;
}

}  // namespace gcnet
