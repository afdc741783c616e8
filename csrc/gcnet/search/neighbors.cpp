#include "gcnet/search/neighbors.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "gcnet/core/errors.hpp"

namespace gcnet {

namespace {
// Grids where they fit, trees for the rest.
template <class BuildGrid>
SearchIndex build_index(const StackedCloud& supports, BuildGrid&& build_grid) {
  SearchIndex index;
  const size_t num_clouds = supports.num_clouds();
  index.grids.resize(num_clouds);
  index.trees.resize(num_clouds);
  for (size_t b = 0; b < num_clouds; ++b) {
    index.grids[b] = build_grid(b);
    if (!index.grids[b] && supports.length(b) > 0) index.trees[b] = std::make_unique<CloudTree>(supports, b);
  }
  return index;
}
}  // namespace

std::unique_ptr<CellGrid> build_radius_grid(const StackedCloud& supports, size_t b, double radius,
                                            size_t max_neighbors, int num_threads) {
  // Unbounded: cells of half the radius; the 5 x 5 x 5 block around a query covers the
  // radius, and trimming its rows to the sphere scans far fewer points than a 3 x 3 x 3
  // block of radius-sized cells would. Bounded: cells sized for k (at most the radius) find
  // the k-th neighbour sooner where the cloud is dense (half-radius cells measured 20 %
  // more instructions on the KPConv pyramid).
  return max_neighbors == 0 ? CellGrid::build(supports, b, 0.5 * radius, num_threads)
                            : CellGrid::build_for_knn(supports, b, max_neighbors, num_threads, radius);
}

SearchIndex build_radius_index(const StackedCloud& supports, double radius, size_t max_neighbors, int num_threads) {
  return build_index(supports,
                     [&](size_t b) { return build_radius_grid(supports, b, radius, max_neighbors, num_threads); });
}

SearchIndex build_knn_index(const StackedCloud& supports, size_t k, int num_threads) {
  return build_index(supports, [&](size_t b) { return CellGrid::build_for_knn(supports, b, k, num_threads); });
}

namespace {

void check_batches(const StackedCloud& queries, const StackedCloud& supports, size_t num_indexed) {
  require(queries.num_clouds() == supports.num_clouds(),
          "query_lengths and support_lengths must describe the same number of clouds (" +
              std::to_string(queries.num_clouds()) + " vs " + std::to_string(supports.num_clouds()) + ")");
  require(num_indexed == supports.num_clouds(), "internal error: one search index per support cloud expected");
  require(supports.size() < static_cast<size_t>(std::numeric_limits<int32_t>::max()),
          "supports: at most 2^31 - 2 points (int32 neighbour indices)");
}

NeighborLists empty_lists(size_t num_queries, size_t capacity, int32_t pad, bool with_distances) {
  NeighborLists out;
  out.k = capacity;
  out.indices.assign(num_queries * capacity, pad);
  if (with_distances) out.distances.assign(num_queries * capacity, std::numeric_limits<float>::infinity());
  return out;
}

// Writes one query's results into its dense row.
struct RowWriter {
  NeighborLists& out;
  bool with_distances;
  int64_t offset;
  void operator()(int64_t i, const uint32_t* idx, const float* sq, size_t count) const {
    int32_t* row = out.indices.data() + static_cast<size_t>(i) * out.k;
    for (size_t j = 0; j < count; ++j) row[j] = static_cast<int32_t>(idx[j] + offset);
    if (with_distances) {
      float* drow = out.distances.data() + static_cast<size_t>(i) * out.k;
      for (size_t j = 0; j < count; ++j) drow[j] = std::sqrt(sq[j]);
    }
  }
};

// Counts points within the radius, for the unbounded case's row width.
template <class Index>
size_t widest_neighborhood(const StackedCloud& queries, size_t b, const Index& index, float max_sq, int num_threads) {
  size_t widest = 0;
#pragma omp parallel for num_threads(num_threads) schedule(dynamic, 512) reduction(max : widest)
  for (int64_t i = queries.offsets[b]; i < queries.offsets[b + 1]; ++i) {
    CountWithinResultSet counter(max_sq);
    index.search(counter, queries.point(static_cast<size_t>(i)));
    widest = std::max(widest, counter.size());
  }
  return widest;
}

}  // namespace

NeighborLists radius_neighbors(const StackedCloud& queries, const StackedCloud& supports, const SearchIndex& index,
                               double radius, int64_t max_neighbors, bool with_distances, int num_threads) {
  require(std::isfinite(radius) && radius > 0, "radius must be a positive finite number");
  check_batches(queries, supports, index.grids.size());
  const float max_sq = static_cast<float>(radius * radius);

  size_t capacity = max_neighbors > 0 ? static_cast<size_t>(max_neighbors) : 0;
  if (max_neighbors <= 0)
    for (size_t b = 0; b < queries.num_clouds(); ++b)
      index.with_cloud(b, [&](const auto& cloud_index) {
        capacity = std::max(capacity, widest_neighborhood(queries, b, cloud_index, max_sq, num_threads));
      });
  NeighborLists out = empty_lists(queries.size(), capacity, static_cast<int32_t>(supports.size()), with_distances);
  if (capacity == 0) return out;
  for (size_t b = 0; b < queries.num_clouds(); ++b)
    index.with_cloud(b, [&](const auto& cloud_index) {
      const RowWriter write{out, with_distances, cloud_index.offset()};
      detail::search_cloud(queries, b, cloud_index, query_order(cloud_index, queries, b, num_threads), capacity,
                           max_sq, num_threads, write);
    });
  return out;
}

NeighborLists knn(const StackedCloud& queries, const StackedCloud& supports, const SearchIndex& index, size_t k,
                  int num_threads) {
  check_batches(queries, supports, index.grids.size());
  for (size_t b = 0; b < queries.num_clouds(); ++b)
    if (queries.length(b) > 0)
      require(static_cast<size_t>(supports.length(b)) >= k,
              "k=" + std::to_string(k) + " is larger than the number of supports (" +
                  std::to_string(supports.length(b)) + ") in cloud " + std::to_string(b));
  NeighborLists out = empty_lists(queries.size(), k, static_cast<int32_t>(supports.size()), true);
  for (size_t b = 0; b < queries.num_clouds(); ++b)
    index.with_cloud(b, [&](const auto& cloud_index) {
      const RowWriter write{out, true, cloud_index.offset()};
      detail::search_cloud(queries, b, cloud_index, query_order(cloud_index, queries, b, num_threads), k,
                           std::numeric_limits<float>::max(), num_threads, write);
    });
  return out;
}

}  // namespace gcnet
