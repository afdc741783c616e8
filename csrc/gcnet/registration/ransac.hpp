#pragma once
// RANSAC over putative correspondences with 3-point minimal sets.

#include <cstddef>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace gcnet {

struct RansacParams {
  double inlier_threshold = 0.05;   // a pair is an inlier when |T src - tgt| < threshold
  size_t max_iterations = 1000000;  // minimal sets drawn at most
  double confidence = 0.999;        // stop once an all-inlier draw is this likely to have happened
  double edge_ratio = 0.9;          // edge-length consistency of a minimal set; <= 0 disables
  uint64_t seed = 0;
  // After the least-squares refit on the inliers, polish the model by graduated non-convexity
  // (Geman-McClure reweighting, the scale shrinking from the threshold to half of it), kept
  // only if it keeps >= 90 % of the inliers. Off: the refit is the result.
  bool polish = true;
};

struct RansacResult {
  Eigen::Matrix4d transformation = Eigen::Matrix4d::Identity();
  std::vector<uint8_t> inliers;  // per correspondence
  size_t num_inliers = 0;
  size_t iterations = 0;  // minimal sets drawn
  double inlier_rmse = 0;
  bool converged = false;
};

// src and tgt hold the n corresponding points (3n floats each, ideally re-centred). Minimal
// set h is drawn from a generator seeded by (seed, h) and sets are scored in fixed-size
// chunks, so the result is the same for a seed at any thread count. The best model is refit
// by least squares on its inliers, then (params.polish) polished by GNC.
RansacResult ransac(const float* src, const float* tgt, size_t n, const RansacParams& params, int num_threads);

}  // namespace gcnet
