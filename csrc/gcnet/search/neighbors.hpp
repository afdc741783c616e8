#pragma once
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/search/cell_grid.hpp"
#include "gcnet/search/kdtree.hpp"
#include "gcnet/search/result_sets.hpp"

namespace gcnet {

// Dense neighbour lists: row i holds query i's neighbours, nearest first (ties by index), as
// indices into the stacked supports, padded with the support count; distances are Euclidean,
// padded with +inf.
struct NeighborLists {
  std::vector<int32_t> indices;  // num_queries x k
  std::vector<float> distances;  // num_queries x k, empty unless requested
  size_t k = 0;
};

// What answers neighbour queries on a batch of supports, cloud by cloud: a cell grid where the
// cloud is dense enough for one, a k-d tree elsewhere. Any index answers any query exactly;
// how it was built only tunes the speed.
struct SearchIndex {
  std::vector<std::unique_ptr<CellGrid>> grids;  // null where a tree is used
  Forest trees;                                  // null where a grid is used

  // Calls f(grid_or_tree) for cloud b; nothing for an empty cloud.
  template <class F>
  void with_cloud(size_t b, F&& f) const {
    if (grids[b])
      f(*grids[b]);
    else if (trees[b])
      f(*trees[b]);
  }
};
// The length of the longest cloud of a batch: no neighbour list can be longer.
size_t longest_cloud(const StackedCloud& cloud);

// Refuses (ResultTooLarge, before anything is allocated) dense neighbour lists of
// num_queries x width entries beyond kMaxResultBytes, naming max_neighbors (> 0) or the
// radius (unbounded searches; `estimated`: the width is a sample's).
void require_neighbor_lists_fit(size_t num_queries, int64_t max_neighbors, size_t width, bool with_distances,
                                double radius, bool estimated);

// A search radius: positive, finite and at most kMaxCoordinate (float32 squares it).
inline void require_radius(double radius, const std::string& name) {
  require(std::isfinite(radius) && radius > 0, name + " must be a positive finite number");
  if (radius <= kMaxCoordinate) return;
  char text[96];
  std::snprintf(text, sizeof text, " must be at most %.0e (float32 working precision), got %g", kMaxCoordinate, radius);
  throw std::invalid_argument(name + text);
}

// Tuned for searches within `radius`, keeping at most max_neighbors (0 = all).
SearchIndex build_radius_index(const StackedCloud& supports, double radius, size_t max_neighbors, int num_threads);
// The grid build_radius_index uses for cloud b; null where it takes a tree instead.
std::unique_ptr<CellGrid> build_radius_grid(const StackedCloud& supports, size_t b, double radius, size_t max_neighbors,
                                            int num_threads);
// Tuned for k-nearest searches.
SearchIndex build_knn_index(const StackedCloud& supports, size_t k, int num_threads);

// Supports within `radius` (inclusive) of each query, searched only in the query's own cloud.
// max_neighbors > 0 keeps the nearest max_neighbors (k = max_neighbors); otherwise k is the
// largest count. Lists beyond kMaxResultBytes are refused (ResultTooLarge) before they are
// allocated.
// The queries must share the supports' centres (make_stacked_cloud with `centres`).
NeighborLists radius_neighbors(const StackedCloud& queries, const StackedCloud& supports, const SearchIndex& index,
                               double radius, int64_t max_neighbors, bool with_distances, int num_threads);

// The exact k nearest supports of each query within its own cloud; every cloud that has
// queries must have at least k supports.
NeighborLists knn(const StackedCloud& queries, const StackedCloud& supports, const SearchIndex& index, size_t k,
                  int num_threads);

// The order in which to run the queries of cloud b against an index: spatially coherent, so
// consecutive queries touch the same memory.
inline std::vector<uint32_t> query_order(const CellGrid& grid, const StackedCloud& queries, size_t b, int threads) {
  return cell_order(grid, queries, b, threads);
}
inline std::vector<uint32_t> query_order(const CloudTree&, const StackedCloud& queries, size_t b, int threads) {
  return coherent_order(queries, b, threads);
}

// The `max_neighbors` nearest supports within `radius` of every point of `cloud`, as local
// indices in no particular order (for kernels that consume neighbourhoods as sets, like PCA
// normals): calls visit(cloud, i, local_indices, count) for each point i, from several threads.
template <class Visit>
void for_each_neighborhood(const StackedCloud& cloud, size_t max_neighbors, double radius, int num_threads,
                           Visit&& visit);

}  // namespace gcnet

#include "gcnet/search/neighbors_impl.hpp"
