#pragma once
// Fast Point Feature Histograms (Rusu et al. 2009, 33 bins, as Open3D defines them) at
// several radii from one neighbour search.

#include <cstddef>
#include <cstdint>
#include <vector>

#include "gcnet/core/stacked_cloud.hpp"

namespace gcnet {

// FPFH of the points `keypoints` (indices into the single cloud `cloud`; empty = all) at each
// radius of `radii`, with neighbours from the whole cloud. One search at the largest radius
// serves every radius: a point's neighbours within a smaller radius are a prefix of its
// nearest-first list. max_neighbors > 0 keeps only the nearest max_neighbors (the point
// itself included) per radius, as Open3D's hybrid search does; 0 keeps all.
// normals: 3N floats, unit. Returns one keypoints x 33 row-major block per radius.
std::vector<std::vector<float>> fpfh(const StackedCloud& cloud, const float* normals,
                                     const std::vector<int64_t>& keypoints, const std::vector<double>& radii,
                                     size_t max_neighbors, int num_threads);

}  // namespace gcnet
