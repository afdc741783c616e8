#pragma once
// Point pair features for GCNet's geometry-guided encoding: for each point i
// and each neighbour j within a radius, with d = x_j - x_i,
//   (angle(d, n_i), angle(d, n_j), angle(n_i, n_j), |d|),
// angle(a, b) = atan2(|a x b|, a . b) in [0, pi] (0 when either vector is zero).

#include <cstddef>
#include <vector>

#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/search/neighbors.hpp"

namespace gcnet {

constexpr size_t kPPFDims = 4;

struct PointPairFeatures {
  NeighborLists neighbors;      // N x k: the radius search's rows (the point itself included),
                                // nearest first, ties by index, padded with N
  std::vector<float> features;  // N x k x 4, zero where the row is padded
};

// PPF of every point of `cloud` with its nearest `k` neighbours (of its own cloud) within
// `radius`, k columns. Results beyond kMaxResultBytes are refused before allocation. normals: 3N floats, used as given
// (unit normals expected). Each row is computed on its own, so the result does not depend on the thread count.
PointPairFeatures point_pair_features(const StackedCloud& cloud, const float* normals, double radius, size_t k,
                                      int num_threads);

}  // namespace gcnet
