#include "gcnet/neighbors.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "gcnet/errors.hpp"

namespace gcnet {

Forest build_forest(const StackedCloud& cloud, int num_threads) {
  const int64_t num_clouds = static_cast<int64_t>(cloud.num_clouds());
  Forest forest(num_clouds);
#pragma omp parallel for num_threads(std::max(1, std::min<int>(num_threads, static_cast<int>(num_clouds)))) \
    schedule(dynamic, 1)
  for (int64_t b = 0; b < num_clouds; ++b) forest[b] = std::make_unique<CloudTree>(cloud, static_cast<size_t>(b));
  return forest;
}

namespace {

void check_batches(const StackedCloud& queries, const StackedCloud& supports, const Forest& forest) {
  require(queries.num_clouds() == supports.num_clouds(),
          "query_lengths and support_lengths must describe the same number of clouds (" +
              std::to_string(queries.num_clouds()) + " vs " + std::to_string(supports.num_clouds()) + ")");
  require(forest.size() == supports.num_clouds(), "internal error: one tree per support cloud expected");
}

// Runs `capacity`-bounded searches for every query and writes dense rows.
NeighborLists search_all(const StackedCloud& queries, const StackedCloud& supports, const Forest& forest,
                         size_t capacity, float max_sq, bool with_distances, int num_threads) {
  NeighborLists out;
  out.k = capacity;
  const size_t nq = queries.size();
  const int32_t pad = static_cast<int32_t>(supports.size());
  out.indices.assign(nq * capacity, pad);
  if (with_distances) out.distances.assign(nq * capacity, std::numeric_limits<float>::infinity());
  if (capacity == 0) return out;

  for (size_t b = 0; b < queries.num_clouds(); ++b) {
    const CloudTree& tree = *forest[b];
    if (tree.size() == 0) continue;
    const int64_t begin = queries.offsets[b], end = queries.offsets[b + 1];
#pragma omp parallel num_threads(num_threads)
    {
      std::vector<uint32_t> idx(capacity);
      std::vector<float> sq(capacity);
#pragma omp for schedule(dynamic, 512)
      for (int64_t i = begin; i < end; ++i) {
        NearestWithinResultSet result(idx.data(), sq.data(), capacity, max_sq);
        tree.search(result, queries.point(static_cast<size_t>(i)));
        int32_t* row = out.indices.data() + static_cast<size_t>(i) * capacity;
        for (size_t j = 0; j < result.size(); ++j) row[j] = static_cast<int32_t>(idx[j] + tree.offset());
        if (with_distances) {
          float* drow = out.distances.data() + static_cast<size_t>(i) * capacity;
          for (size_t j = 0; j < result.size(); ++j) drow[j] = std::sqrt(sq[j]);
        }
      }
    }
  }
  return out;
}

}  // namespace

NeighborLists radius_neighbors(const StackedCloud& queries, const StackedCloud& supports, const Forest& forest,
                               double radius, int64_t max_neighbors, bool with_distances, int num_threads) {
  require(std::isfinite(radius) && radius > 0, "radius must be a positive finite number");
  check_batches(queries, supports, forest);
  require(supports.size() < static_cast<size_t>(std::numeric_limits<int32_t>::max()),
          "supports: at most 2^31 - 2 points (int32 neighbour indices)");
  const float max_sq = static_cast<float>(radius * radius);

  size_t capacity = max_neighbors > 0 ? static_cast<size_t>(max_neighbors) : 0;
  if (max_neighbors <= 0) {
    // Unbounded: a counting pass fixes the row width, then the bounded search fills the rows.
    size_t widest = 0;
    for (size_t b = 0; b < queries.num_clouds(); ++b) {
      const CloudTree& tree = *forest[b];
      if (tree.size() == 0) continue;
#pragma omp parallel for num_threads(num_threads) schedule(dynamic, 512) reduction(max : widest)
      for (int64_t i = queries.offsets[b]; i < queries.offsets[b + 1]; ++i) {
        CountWithinResultSet counter(max_sq);
        tree.search(counter, queries.point(static_cast<size_t>(i)));
        widest = std::max(widest, counter.size());
      }
    }
    capacity = widest;
  }
  return search_all(queries, supports, forest, capacity, max_sq, with_distances, num_threads);
}

NeighborLists knn(const StackedCloud& queries, const StackedCloud& supports, const Forest& forest, size_t k,
                  int num_threads) {
  check_batches(queries, supports, forest);
  require(supports.size() < static_cast<size_t>(std::numeric_limits<int32_t>::max()),
          "supports: at most 2^31 - 2 points (int32 neighbour indices)");
  for (size_t b = 0; b < queries.num_clouds(); ++b)
    if (queries.length(b) > 0)
      require(static_cast<size_t>(supports.length(b)) >= k,
              "k=" + std::to_string(k) + " is larger than the number of supports (" +
                  std::to_string(supports.length(b)) + ") in cloud " + std::to_string(b));
  return search_all(queries, supports, forest, k, std::numeric_limits<float>::max(), true, num_threads);
}

}  // namespace gcnet
