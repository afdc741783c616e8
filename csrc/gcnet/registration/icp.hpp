#pragma once
// Point-to-plane ICP refinement.

#include <cstddef>

#include <Eigen/Core>

#include "gcnet/core/stacked_cloud.hpp"

namespace gcnet {

struct IcpResult {
  Eigen::Matrix4d transformation = Eigen::Matrix4d::Identity();
  size_t iterations = 0;
  double fitness = 0;      // fraction of source points with a target point within inlier_threshold
  double inlier_rmse = 0;  // point-to-point RMS of those pairs
};

// Refines `initial` (T_target_source) by point-to-plane ICP: each iteration pairs every
// transformed source point with its nearest target point (pairs farther than inlier_threshold
// dropped) and solves the linearised least-squares step. source and target are single clouds
// that share one centre (so T applies to their relative coordinates); target_normals: 3M floats.
IcpResult icp_point_to_plane(const StackedCloud& source, const StackedCloud& target, const float* target_normals,
                             const Eigen::Matrix4d& initial, double inlier_threshold, size_t max_iterations,
                             int num_threads);

}  // namespace gcnet
