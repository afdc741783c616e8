#include "gcnet/registration/ransac.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>
#include <vector>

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
    if (begin == 0 && end < n &&
        4.0 * static_cast<double>(count) + 2.0 <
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

// The thresholds every phase compares against, in float32 as the residuals are computed.
struct Thresholds {
  float inlier;  // |T src - tgt| below it: an inlier
  float inlier_sq;
  float edge_ratio;  // <= 0: no edge-length check
};

// The scoring order: a permutation of the n pairs fixed by the seed.
std::vector<uint32_t> scoring_order(uint64_t seed, size_t n) {
  std::vector<uint32_t> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = static_cast<uint32_t>(i);
  uint64_t state = splitmix64(seed ^ 0xA5A5A5A5ull);
  for (size_t i = n - 1; i > 0; --i) {
    state = splitmix64(state);
    std::swap(order[i], order[static_cast<size_t>((state >> 32) * (i + 1) >> 32)]);
  }
  return order;
}

// Hypothesis h: its minimal set drawn and checked (edge lengths, a proper fit, each of its three
// pairs within the threshold of the fit, Open3D's distance checker). False: not worth scoring.
bool draw_hypothesis(const View& view, uint64_t seed, uint64_t h, size_t n, const Thresholds& thr, Eigen::Matrix4d& T) {
  uint32_t idx[3];
  draw_minimal_set(seed, h, n, idx);
  if (thr.edge_ratio > 0 && !edges_consistent(view, idx, thr.edge_ratio, 2 * thr.inlier)) return false;
  if (!fit_rigid(IndexedPairs{view, idx}, 3, T)) return false;
  for (int k = 0; k < 3; ++k) {
    const bool fits = (T.topLeftCorner<3, 3>().cast<float>() * view.s(idx[k]) + T.topRightCorner<3, 1>().cast<float>() -
                       view.t(idx[k]))
                          .squaredNorm() < thr.inlier_sq;
    if (!fits) return false;
  }
  return true;
}

// The best of a set of scored hypotheses: most inliers, ties to the lowest hypothesis index
// (so the winner does not depend on which thread scored what).
struct Best {
  size_t count = 0;
  uint64_t h = std::numeric_limits<uint64_t>::max();
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  void offer(size_t c, uint64_t hyp, const Eigen::Matrix4d& model) {
    if (c > count || (c == count && c > 0 && hyp < h)) {
      count = c;
      h = hyp;
      T = model;
    }
  }
};

// Hypotheses [begin, end) drawn, checked and scored in parallel. Each is scored only until it
// cannot beat floor_count (the best of earlier chunks, fixed during the chunk so the result is
// thread-independent) or its thread's best so far.
Best score_chunk(const View& view, const std::vector<uint32_t>& order, uint64_t seed, uint64_t begin, uint64_t end,
                 size_t floor_count, const Thresholds& thr, int num_threads) {
  const size_t n = order.size();
  Best chunk;
#pragma omp parallel num_threads(num_threads)
  {
    Best local;
#pragma omp for schedule(dynamic, 64) nowait
    for (int64_t h = static_cast<int64_t>(begin); h < static_cast<int64_t>(end); ++h) {
      Eigen::Matrix4d T;
      if (!draw_hypothesis(view, seed, static_cast<uint64_t>(h), n, thr, T)) continue;
      const size_t count = count_inliers(view, order, T, thr.inlier_sq, std::max(floor_count, local.count));
      local.offer(count, static_cast<uint64_t>(h), T);
    }
#pragma omp critical
    chunk.offer(local.count, local.h, local.T);
  }
  return chunk;
}

// The hypothesis search: chunks of kChunk hypotheses until enough have been drawn for the
// confidence at the best inlier count so far (or max_iterations). `drawn` gets how many.
Best search_hypotheses(const View& view, const std::vector<uint32_t>& order, const RansacParams& params,
                       const Thresholds& thr, int num_threads, size_t& drawn) {
  const size_t n = order.size();
  Best best;
  size_t required = params.max_iterations;
  drawn = 0;
  while (drawn < required) {
    const size_t chunk_end = std::min(required, drawn + kChunk);
    const Best chunk = score_chunk(view, order, params.seed, drawn, chunk_end, best.count, thr, num_threads);
    drawn = chunk_end;
    if (chunk.count > best.count) {
      best.count = chunk.count;
      best.T = chunk.T;
      required =
          std::min(params.max_iterations,
                   std::max(drawn, required_iterations(best.count, n, params.confidence, params.max_iterations)));
    }
  }
  return best;
}

// A model with its inliers: mask, count and sum of their squared residuals.
struct Fit {
  Eigen::Matrix4d T;
  std::vector<uint8_t> mask;
  size_t count = 0;
  double sum_sq = 0;
};

Fit fit_with_inliers(const View& view, size_t n, const Eigen::Matrix4d& T, float threshold_sq) {
  Fit fit;
  fit.T = T;
  fit.mask = inlier_mask(view, n, T, threshold_sq, fit.sum_sq);
  fit.count = static_cast<size_t>(std::count(fit.mask.begin(), fit.mask.end(), 1));
  return fit;
}

// Least-squares refit on the inliers of the best hypothesis (`count` of them), repeated while
// it gains inliers; a refit that loses some is dropped.
Fit refit_on_inliers(const View& view, size_t n, const Eigen::Matrix4d& T, size_t count, float threshold_sq) {
  Fit fit;
  fit.T = T;
  fit.mask = inlier_mask(view, n, T, threshold_sq, fit.sum_sq);
  fit.count = count;
  for (int round = 0; round < 5; ++round) {
    Eigen::Matrix4d refit;
    if (!fit_rigid(MaskedPairs{view, fit.mask}, n, refit)) break;
    Fit next = fit_with_inliers(view, n, refit, threshold_sq);
    if (next.count < fit.count) break;
    const bool gained = next.count > fit.count;
    fit = std::move(next);
    if (!gained) break;
  }
  return fit;
}

// The GNC polish. A hard threshold weighs a pair at 0.99 of it like one at 0, so noisy inliers
// pull the fit. Iteratively reweighted least squares with the Geman-McClure kernel, its scale
// shrinking from the threshold to half of it (graduated non-convexity, as in FGR), weighs
// pairs smoothly by their residual. `fit` takes the polished model only if it keeps at least
// 90 % of the inliers.
void gnc_polish(const View& view, size_t n, double inlier_threshold, float threshold_sq, Fit& fit) {
  Eigen::Matrix4d polished = fit.T;
  std::vector<double> weights(n);
  bool polish_ok = true;
  for (double scale = inlier_threshold; polish_ok;) {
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
    if (scale <= 0.5 * inlier_threshold * 1.001) break;
    scale = std::max(scale / 1.4, 0.5 * inlier_threshold);
  }
  if (!polish_ok) return;
  Fit candidate = fit_with_inliers(view, n, polished, threshold_sq);
  if (10 * candidate.count >= 9 * fit.count) fit = std::move(candidate);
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
  const float threshold = static_cast<float>(params.inlier_threshold);
  const Thresholds thr{threshold, threshold * threshold, static_cast<float>(params.edge_ratio)};
  const std::vector<uint32_t> order = scoring_order(params.seed, n);
  const Best best = search_hypotheses(view, order, params, thr, num_threads, result.iterations);
  if (best.count < 3) return result;

  Fit fit = refit_on_inliers(view, n, best.T, best.count, thr.inlier_sq);
  if (params.polish) gnc_polish(view, n, params.inlier_threshold, thr.inlier_sq, fit);
  result.transformation = fit.T;
  result.inliers = std::move(fit.mask);
  result.num_inliers = fit.count;
  result.inlier_rmse = std::sqrt(fit.sum_sq / static_cast<double>(std::max<size_t>(fit.count, 1)));
  result.converged = true;
  return result;
}

}  // namespace gcnet
