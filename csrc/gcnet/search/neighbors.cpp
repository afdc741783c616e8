#include "gcnet/search/neighbors.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"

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

std::unique_ptr<CellGrid> build_radius_grid(const StackedCloud& supports, size_t b, double radius, size_t max_neighbors,
                                            int num_threads) {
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

NeighborLists empty_lists(size_t num_queries, size_t width, int32_t pad, bool with_distances) {
  NeighborLists out;
  out.k = width;
  const size_t entries = checked_product(num_queries, width, "neighbour lists");
  out.indices.assign(entries, pad);
  if (with_distances) out.distances.assign(entries, std::numeric_limits<float>::infinity());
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

// Counts points within the radius, for the unbounded case's row width: the widest count of
// the queries i = begin, begin + step, ... of cloud b (step 1: all of them).
template <class Index>
size_t widest_neighborhood(const StackedCloud& queries, size_t b, const Index& index, float max_sq, int num_threads,
                           int64_t step = 1) {
  size_t widest = 0;
  const int64_t begin = queries.offsets[b], count = (queries.length(b) + step - 1) / step;
  ParallelErrors errors;  // a grid builds its tree for far queries on first use
#pragma omp parallel for num_threads(num_threads) schedule(dynamic, 512) reduction(max : widest)
  for (int64_t j = 0; j < count; ++j)
    errors.run([&] {
      CountWithinResultSet counter(max_sq);
      index.search(counter, queries.point(static_cast<size_t>(begin + j * step)));
      widest = std::max(widest, counter.size());
    });
  errors.rethrow();
  return widest;
}

// Queries sampled per cloud to estimate an unbounded search's row width before counting all.
constexpr int64_t kSampledQueries = 256;

}  // namespace

size_t longest_cloud(const StackedCloud& cloud) {
  int64_t longest = 0;
  for (size_t b = 0; b < cloud.num_clouds(); ++b) longest = std::max(longest, cloud.length(b));
  return static_cast<size_t>(longest);
}

void require_neighbor_lists_fit(size_t num_queries, int64_t max_neighbors, size_t width, bool with_distances,
                                double radius, bool estimated) {
  char what[192];
  if (max_neighbors > 0)
    std::snprintf(what, sizeof what, "max_neighbors=%lld over %zu queries", static_cast<long long>(max_neighbors),
                  num_queries);
  else
    std::snprintf(what, sizeof what, "radius=%g over %zu queries%s", radius, num_queries,
                  estimated ? " (estimated from a sample of them)" : "");
  require_result_fits(static_cast<double>(num_queries) * static_cast<double>(width), with_distances ? 8.0 : 4.0, what,
                      max_neighbors > 0 ? "pass a smaller max_neighbors"
                                        : "pass max_neighbors to keep only the nearest few, or a smaller radius");
}

NeighborLists radius_neighbors(const StackedCloud& queries, const StackedCloud& supports, const SearchIndex& index,
                               double radius, int64_t max_neighbors, bool with_distances, int num_threads) {
  require_radius(radius, "radius");
  check_batches(queries, supports, index.grids.size());
  const float max_sq = static_cast<float>(radius * radius);

  // Rows are max_neighbors wide; the search itself never looks for more than a cloud holds
  // (the rest of a row is padding), so a huge max_neighbors sizes no buffer.
  size_t width = max_neighbors > 0 ? static_cast<size_t>(max_neighbors) : 0;
  if (max_neighbors <= 0) {
    // A sample first, so a radius that takes in whole clouds fails before the full count.
    size_t sampled = 0;
    bool every_query = true;  // small clouds are sampled whole: the sample is then the answer
    for (size_t b = 0; b < queries.num_clouds(); ++b)
      index.with_cloud(b, [&](const auto& cloud_index) {
        const int64_t step = std::max<int64_t>(1, queries.length(b) / kSampledQueries);
        every_query = every_query && step == 1;
        sampled = std::max(sampled, widest_neighborhood(queries, b, cloud_index, max_sq, num_threads, step));
      });
    require_neighbor_lists_fit(queries.size(), max_neighbors, sampled, with_distances, radius, !every_query);
    width = sampled;
    if (!every_query)
      for (size_t b = 0; b < queries.num_clouds(); ++b)
        index.with_cloud(b, [&](const auto& cloud_index) {
          width = std::max(width, widest_neighborhood(queries, b, cloud_index, max_sq, num_threads));
        });
  }
  require_neighbor_lists_fit(queries.size(), max_neighbors, width, with_distances, radius, false);
  NeighborLists out = empty_lists(queries.size(), width, static_cast<int32_t>(supports.size()), with_distances);
  const size_t capacity = std::min(width, longest_cloud(supports));
  if (capacity == 0) return out;
  for (size_t b = 0; b < queries.num_clouds(); ++b)
    index.with_cloud(b, [&](const auto& cloud_index) {
      const RowWriter write{out, with_distances, cloud_index.offset()};
      detail::search_cloud(queries, b, cloud_index, query_order(cloud_index, queries, b, num_threads), capacity, max_sq,
                           num_threads, write);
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
