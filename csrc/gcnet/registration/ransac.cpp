#include "gcnet/registration/ransac.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "gcnet/core/errors.hpp"
#include "gcnet/registration/rigid.hpp"

namespace gcnet {
namespace {

constexpr size_t kChunk = 2048;  // hypotheses scored between two stopping decisions

uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// Three distinct indices in [0, n) from hypothesis h's own generator.
void draw_minimal_set(uint64_t seed, uint64_t h, size_t n, uint32_t out[3]) {
  uint64_t state = splitmix64(seed * 0x632BE59BD9B4E019ull + h);
  for (int k = 0; k < 3;) {
    state = splitmix64(state);
    const uint32_t candidate = static_cast<uint32_t>((state >> 32) * n >> 32);
    bool fresh = true;
    for (int j = 0; j < k; ++j) fresh = fresh && out[j] != candidate;
    if (fresh) out[k++] = candidate;
  }
}

struct View {
  const float* src;
  const float* tgt;
  Eigen::Vector3f s(size_t i) const { return Eigen::Vector3f(src[3 * i], src[3 * i + 1], src[3 * i + 2]); }
  Eigen::Vector3f t(size_t i) const { return Eigen::Vector3f(tgt[3 * i], tgt[3 * i + 1], tgt[3 * i + 2]); }
};

// Edge-length consistency of a minimal set: each source edge within `ratio` of its target
// edge (Open3D's check), or within 2 x the inlier threshold of it. Two inliers can differ by
// up to that much (each end is off by less than the threshold), so the additive form never
// rejects an all-inlier set, while the ratio alone rejects most of them on short edges when
// the inliers are noisy.
bool edges_consistent(const View& v, const uint32_t idx[3], float ratio, float slack) {
  for (int a = 0; a < 3; ++a)
    for (int b = a + 1; b < 3; ++b) {
      const float ls = (v.s(idx[a]) - v.s(idx[b])).norm(), lt = (v.t(idx[a]) - v.t(idx[b])).norm();
      if ((ls < ratio * lt || lt < ratio * ls) && std::fabs(ls - lt) > slack) return false;
    }
  return true;
}

// Pairs of a minimal set, for fit_rigid.
struct IndexedPairs {
  const View& view;
  const uint32_t* idx;
  Eigen::Vector3d source(size_t i) const { return view.s(idx[i]).cast<double>(); }
  Eigen::Vector3d target(size_t i) const { return view.t(idx[i]).cast<double>(); }
  double weight(size_t) const { return 1.0; }
};

// Pairs with per-pair weights, for the robust polish.
struct WeightedPairs {
  const View& view;
  const std::vector<double>& weights;
  Eigen::Vector3d source(size_t i) const { return view.s(i).cast<double>(); }
  Eigen::Vector3d target(size_t i) const { return view.t(i).cast<double>(); }
  double weight(size_t i) const { return weights[i]; }
};

// Pairs selected by an inlier mask, for the final refit.
struct MaskedPairs {
  const View& view;
  const std::vector<uint8_t>& mask;
  Eigen::Vector3d source(size_t i) const { return view.s(i).cast<double>(); }
  Eigen::Vector3d target(size_t i) const { return view.t(i).cast<double>(); }
  double weight(size_t i) const { return mask[i] ? 1.0 : 0.0; }
};

// Inliers of T among all n pairs, visited in `order` (a fixed random permutation, so any
// prefix is a fair sample). Gives up, returning a count <= give_up_at, once the remaining
// pairs cannot lift the count above give_up_at, or early on when the first block holds far
// fewer inliers than a model beating give_up_at would show there (the preemptive test that
// keeps hopeless minimal sets cheap at low inlier ratios).
size_t count_inliers(const View& v, const std::vector<uint32_t>& order, const Eigen::Matrix4d& T, float threshold_sq,
                     size_t give_up_at) {
  const size_t n = order.size();
  const Eigen::Matrix3f R = T.topLeftCorner<3, 3>().cast<float>();
  const Eigen::Vector3f t = T.topRightCorner<3, 1>().cast<float>();
  size_t count = 0;
  constexpr size_t kBlock = 256;
  for (size_t begin = 0; begin < n; begin += kBlock) {
    const size_t end = std::min(n, begin + kBlock);
    for (size_t k = begin; k < end; ++k) {
      const size_t i = order[k];
      const float* s = v.src + 3 * i;
      const float* q = v.tgt + 3 * i;
      const float dx = R(0, 0) * s[0] + R(0, 1) * s[1] + R(0, 2) * s[2] + t[0] - q[0];
      const float dy = R(1, 0) * s[0] + R(1, 1) * s[1] + R(1, 2) * s[2] + t[1] - q[1];
      const float dz = R(2, 0) * s[0] + R(2, 1) * s[1] + R(2, 2) * s[2] + t[2] - q[2];
      count += (dx * dx + dy * dy + dz * dz < threshold_sq);
    }
    if (count + (n - end) <= give_up_at) return count;
    // A model with more than give_up_at inliers shows about give_up_at * end / n of them in
    // the first `end` pairs; below a quarter of that (and under 2) it is almost surely not one.
    if (begin == 0 && end < n && 4.0 * static_cast<double>(count) + 2.0 <
                                     static_cast<double>(give_up_at) * static_cast<double>(end) / static_cast<double>(n))
      return count;
  }
  return count;
}

std::vector<uint8_t> inlier_mask(const View& v, size_t n, const Eigen::Matrix4d& T, float threshold_sq,
                                 double& sum_sq) {
  const Eigen::Matrix3f R = T.topLeftCorner<3, 3>().cast<float>();
  const Eigen::Vector3f t = T.topRightCorner<3, 1>().cast<float>();
  std::vector<uint8_t> mask(n);
  sum_sq = 0;
  for (size_t i = 0; i < n; ++i) {
    const float d = (R * v.s(i) + t - v.t(i)).squaredNorm();
    mask[i] = d < threshold_sq;
    if (mask[i]) sum_sq += d;
  }
  return mask;
}

size_t required_iterations(size_t inliers, size_t n, double confidence, size_t cap) {
  const double w = static_cast<double>(inliers) / static_cast<double>(n);
  const double p_good = w * w * w;
  if (p_good <= 0) return cap;
  if (p_good >= 1) return 1;
  const double k = std::log(1 - confidence) / std::log1p(-p_good);
  return k >= static_cast<double>(cap) ? cap : std::max<size_t>(1, static_cast<size_t>(std::ceil(k)));
}

}  // namespace

RansacResult ransac(const float* src, const float* tgt, size_t n, const RansacParams& params, int num_threads) {
  require(std::isfinite(params.inlier_threshold) && params.inlier_threshold > 0,
          "inlier_threshold must be a positive finite number");
  require(params.max_iterations >= 1, "max_iterations must be >= 1");
  require(params.confidence > 0 && params.confidence < 1, "confidence must be in (0, 1)");
  require(n < std::numeric_limits<uint32_t>::max(), "too many correspondences (at most 2^32 - 1)");
  RansacResult result;
  result.inliers.assign(n, 0);
  if (n < 3) return result;

  const View view{src, tgt};
  // The scoring order: a permutation fixed by the seed.
  std::vector<uint32_t> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = static_cast<uint32_t>(i);
  uint64_t state = splitmix64(params.seed ^ 0xA5A5A5A5ull);
  for (size_t i = n - 1; i > 0; --i) {
    state = splitmix64(state);
    std::swap(order[i], order[static_cast<size_t>((state >> 32) * (i + 1) >> 32)]);
  }
  const float threshold = static_cast<float>(params.inlier_threshold);
  const float threshold_sq = threshold * threshold;
  const float ratio = static_cast<float>(params.edge_ratio);

  size_t best_count = 0;
  Eigen::Matrix4d best_T = Eigen::Matrix4d::Identity();
  size_t required = params.max_iterations;
  size_t drawn = 0;
  while (drawn < required) {
    const size_t chunk_end = std::min(required, drawn + kChunk);
    const size_t floor_count = best_count;  // fixed during the chunk: keeps the result thread-independent
    size_t chunk_best = 0;
    uint64_t chunk_best_h = std::numeric_limits<uint64_t>::max();
    Eigen::Matrix4d chunk_T = Eigen::Matrix4d::Identity();
#pragma omp parallel num_threads(num_threads)
    {
      size_t local_best = 0;
      uint64_t local_h = std::numeric_limits<uint64_t>::max();
      Eigen::Matrix4d local_T = Eigen::Matrix4d::Identity();
#pragma omp for schedule(dynamic, 64) nowait
      for (int64_t h = static_cast<int64_t>(drawn); h < static_cast<int64_t>(chunk_end); ++h) {
        uint32_t idx[3];
        draw_minimal_set(params.seed, static_cast<uint64_t>(h), n, idx);
        if (ratio > 0 && !edges_consistent(view, idx, ratio, 2 * threshold)) continue;
        Eigen::Matrix4d T;
        if (!fit_rigid(IndexedPairs{view, idx}, 3, T)) continue;
        // The minimal set itself must fit within the threshold (Open3D's distance checker).
        bool fits = true;
        for (int k = 0; k < 3 && fits; ++k)
          fits = (T.topLeftCorner<3, 3>().cast<float>() * view.s(idx[k]) + T.topRightCorner<3, 1>().cast<float>() -
                  view.t(idx[k]))
                     .squaredNorm() < threshold_sq;
        if (!fits) continue;
        const size_t count = count_inliers(view, order, T, threshold_sq, std::max(floor_count, local_best));
        const uint64_t hu = static_cast<uint64_t>(h);
        if (count > local_best || (count == local_best && count > 0 && hu < local_h)) {
          local_best = count;
          local_h = hu;
          local_T = T;
        }
      }
#pragma omp critical
      if (local_best > chunk_best || (local_best == chunk_best && local_best > 0 && local_h < chunk_best_h)) {
        chunk_best = local_best;
        chunk_best_h = local_h;
        chunk_T = local_T;
      }
    }
    drawn = chunk_end;
    if (chunk_best > best_count) {
      best_count = chunk_best;
      best_T = chunk_T;
      required = std::min(params.max_iterations, std::max(drawn, required_iterations(best_count, n, params.confidence,
                                                                                     params.max_iterations)));
    }
  }
  result.iterations = drawn;
  if (best_count < 3) return result;

  // Least-squares refit on the inliers, repeated while it gains inliers.
  double sum_sq = 0;
  std::vector<uint8_t> mask = inlier_mask(view, n, best_T, threshold_sq, sum_sq);
  size_t count = best_count;
  for (int round = 0; round < 5; ++round) {
    Eigen::Matrix4d refit;
    if (!fit_rigid(MaskedPairs{view, mask}, n, refit)) break;
    double refit_sq = 0;
    std::vector<uint8_t> refit_mask = inlier_mask(view, n, refit, threshold_sq, refit_sq);
    const size_t refit_count = static_cast<size_t>(std::count(refit_mask.begin(), refit_mask.end(), 1));
    if (refit_count < count) break;
    const bool gained = refit_count > count;
    best_T = refit;
    mask.swap(refit_mask);
    count = refit_count;
    sum_sq = refit_sq;
    if (!gained) break;
  }

  // Polish: a hard threshold weighs a pair at 0.99 of it like one at 0, so noisy inliers pull
  // the fit. Iteratively reweighted least squares with the Geman-McClure kernel, its scale
  // shrinking from the threshold to half of it (graduated non-convexity, as in FGR), weighs
  // pairs smoothly by their residual. Kept only if it keeps nearly all the inliers.
  Eigen::Matrix4d polished = best_T;
  std::vector<double> weights(n);
  bool polish_ok = true;
  for (double scale = params.inlier_threshold; polish_ok;) {
    for (int it = 0; it < 5 && polish_ok; ++it) {
      const Eigen::Matrix3f R = polished.topLeftCorner<3, 3>().cast<float>();
      const Eigen::Vector3f t = polished.topRightCorner<3, 1>().cast<float>();
      const double s2 = scale * scale;
      for (size_t i = 0; i < n; ++i) {
        const double r2 = (R * view.s(i) + t - view.t(i)).squaredNorm();
        const double w = s2 / (s2 + r2);
        weights[i] = w * w;
      }
      polish_ok = fit_rigid(WeightedPairs{view, weights}, n, polished);
    }
    if (scale <= 0.5 * params.inlier_threshold * 1.001) break;
    scale = std::max(scale / 1.4, 0.5 * params.inlier_threshold);
  }
  if (polish_ok) {
    double polished_sq = 0;
    std::vector<uint8_t> polished_mask = inlier_mask(view, n, polished, threshold_sq, polished_sq);
    const size_t polished_count = static_cast<size_t>(std::count(polished_mask.begin(), polished_mask.end(), 1));
    if (10 * polished_count >= 9 * count) {
      best_T = polished;
      mask.swap(polished_mask);
      count = polished_count;
      sum_sq = polished_sq;
    }
  }
  result.transformation = best_T;
  result.inliers = std::move(mask);
  result.num_inliers = count;
  result.inlier_rmse = std::sqrt(sum_sq / static_cast<double>(std::max<size_t>(count, 1)));
  result.converged = true;
  return result;
}

}  // namespace gcnet
