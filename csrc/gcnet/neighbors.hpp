#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

#include "gcnet/kdtree.hpp"
#include "gcnet/stacked_cloud.hpp"

namespace gcnet {

// Dense neighbour lists: row i holds query i's neighbours, nearest first (ties by index), as
// indices into the stacked supports, padded with the support count; distances are Euclidean,
// padded with +inf.
struct NeighborLists {
  std::vector<int32_t> indices;   // num_queries x k
  std::vector<float> distances;   // num_queries x k, empty unless requested
  size_t k = 0;
};

// Supports within `radius` (inclusive) of each query, searched only in the query's own cloud.
// max_neighbors > 0 keeps the nearest max_neighbors; otherwise k is the largest count.
// The queries must share the supports' centres (make_stacked_cloud with `centres`).
NeighborLists radius_neighbors(const StackedCloud& queries, const StackedCloud& supports, const Forest& forest,
                               double radius, int64_t max_neighbors, bool with_distances, int num_threads);

// The exact k nearest supports of each query within its own cloud; every cloud that has
// queries must have at least k supports.
NeighborLists knn(const StackedCloud& queries, const StackedCloud& supports, const Forest& forest, size_t k,
                  int num_threads);

}  // namespace gcnet
