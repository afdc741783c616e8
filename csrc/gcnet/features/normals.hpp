#pragma once
#include <cstddef>
#include <vector>

#include <Eigen/Core>

#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/search/neighbors.hpp"

namespace gcnet {

// Unit normals (3 * N floats) by PCA of each point's neighbourhood: its `max_neighbors`
// nearest points in its own cloud, limited to `radius` when radius > 0 (Open3D's hybrid
// search). A neighbourhood of fewer than 3 points, or one with no spread, gets (0, 0, 1)
// (Open3D's own normals, open3d_normals.hpp, give (1, 0, 0) there). With a viewpoint (caller's frame) each normal is
// flipped to face it; otherwise the sign is whatever the eigen solver returns.
std::vector<float> estimate_normals(const StackedCloud& cloud, size_t max_neighbors, double radius,
                                    const Eigen::Vector3d* viewpoint, int num_threads);

}  // namespace gcnet
