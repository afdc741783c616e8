#pragma once
// Template machinery behind neighbors.hpp: one search loop for every index type.

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <type_traits>

#include "gcnet/core/parallel.hpp"
#include "gcnet/search/neighbors.hpp"

namespace gcnet {
namespace detail {

// One query's search through the index's own search(), results copied out (nearest first;
// in no order with ResultSet = NearestSetResultSet). Returns the count.
template <class Index, class ResultSet>
size_t search_one(const Index& index, ResultSet& result, const float* query, uint32_t* idx, float* sq) {
  result.reset();
  index.search(result, query);
  result.finish();
  const size_t count = result.size();
  for (size_t m = 0; m < count; ++m) {
    idx[m] = result.index(m);
    sq[m] = result.sq_distance(m);
  }
  return count;
}

// Moves the `keep` smallest of keys[0..count) to the front (sorted when `sorted`) and returns
// how many that is. Keys are distinct (they carry the point index). Short lists are ranked by
// counting, a branch-free O(count^2) pass that vectorises and also leaves them sorted; longer
// ones go through nth_element.
constexpr size_t kRankSelectMax = 96;

inline size_t select_nearest(uint64_t* keys, size_t count, size_t keep, bool sorted) {
  if (count <= kRankSelectMax) {
    uint64_t ranked[kRankSelectMax];
    for (size_t i = 0; i < count; ++i) {
      const uint64_t key = keys[i];
      uint64_t rank = 0;
      for (size_t j = 0; j < count; ++j) rank += keys[j] < key;
      if (rank < keep) ranked[rank] = key;
    }
    const size_t kept = std::min(count, keep);
    std::copy(ranked, ranked + kept, keys);
    return kept;
  }
  if (count > keep) std::nth_element(keys, keys + keep - 1, keys + count);
  const size_t kept = std::min(count, keep);
  if (sorted) std::sort(keys, keys + kept);
  return kept;
}

// The queries of one grid cell share one candidate block: the 5 x 5 x 5 cells around it,
// gathered once, scanned contiguously (vectorised) by each query, the answer selected with
// nth_element. The block is exact for a query when no point outside it could enter the
// answer (its k-th candidate, or the radius when fewer qualify, lies inside its clearance);
// otherwise, and for blocks too big to share, the query runs the ordinary grid search.
// Same keys (distance, index) as the result sets, so the same answer either way.
constexpr int64_t kSharedRing = 2;

template <class Emit, class ResultSet>
void search_cells_shared(const StackedCloud& queries, size_t b, const CellGrid& grid,
                         const std::vector<uint32_t>& order, size_t capacity, float max_sq, int num_threads,
                         Emit& emit) {
  constexpr bool kSorted = !std::is_same_v<ResultSet, NearestSetResultSet>;
  const int64_t begin = queries.offsets[b];
  const size_t n = order.size();
  auto query = [&](size_t j) { return queries.point(static_cast<size_t>(begin + order[j])); };
  std::vector<size_t> runs;  // runs of consecutive queries (in cell order) in one cell
  {
    uint64_t previous = 0;
    for (size_t j = 0; j < n; ++j) {
      const uint64_t key = grid.clamped_key(query(j));
      if (j == 0 || key != previous) runs.push_back(j);
      previous = key;
    }
    runs.push_back(n);
  }
  const size_t max_shared = 64 * capacity + 1024;
  // A radius no longer than a cell is covered by the 3 x 3 x 3 block (about a third of the
  // candidates of the 5 x 5 x 5 one on a surface).
  const int64_t ring = std::sqrt(static_cast<double>(max_sq)) <= grid.cell_edge() ? 1 : kSharedRing;
  const int64_t num_runs = static_cast<int64_t>(runs.size()) - 1;
  ParallelErrors errors;
#pragma omp parallel num_threads(num_threads)
  {
    std::optional<ResultSet> result_storage;
    CellGrid::Block block;
    std::vector<float> sq_block;
    std::vector<uint64_t> keys;
    std::vector<uint32_t> idx;
    std::vector<float> sq;
    errors.run([&] {
      result_storage.emplace(capacity, max_sq);
      idx.resize(capacity);
      sq.resize(capacity);
    });
#pragma omp for schedule(dynamic, 8)
    for (int64_t r = 0; r < num_runs; ++r)
      errors.run([&] {
        ResultSet& result = *result_storage;
        grid.gather_block(query(runs[r]), ring, block);
        const size_t m = block.index.size();
        const bool shared = m <= max_shared;
        if (shared) sq_block.resize(m);
        float hint = -1.0f;
        for (size_t j = runs[r]; j < runs[r + 1]; ++j) {
          const float* q = query(j);
          const int64_t i = begin + order[j];
          size_t count = 0;
          bool exact = false;
          if (shared) {
            const float qx = q[0], qy = q[1], qz = q[2];
            const float* __restrict xs = block.x.data();
            const float* __restrict ys = block.y.data();
            const float* __restrict zs = block.z.data();
            float* __restrict d2 = sq_block.data();
            for (size_t t = 0; t < m; ++t) {
              const float dx = xs[t] - qx, dy = ys[t] - qy, dz = zs[t] - qz;
              d2[t] = dx * dx + dy * dy + dz * dz;
            }
            // Only candidates nearer than the block's clearance can make an exact answer, so
            // that bounds the search from the start (and a k-nearest search without a radius).
            const float clear = grid.clearance(block, q);
            const float clear_sq = clear > 0 ? clear * clear : -1.0f;
            float bound = std::min(max_sq, clear_sq);
            auto count_within = [&](float limit) {
              size_t c = 0;
              for (size_t t = 0; t < m; ++t) c += d2[t] <= limit;  // vectorised
              return c;
            };
            size_t within = count_within(bound);
            // Narrow the bound by bisection while it keeps >= capacity candidates: counting is a
            // vectorised pass, far cheaper than nth_element over the whole radius.
            // The previous query of the cell (a close neighbour) gives the first guess.
            float guess = hint > 0 ? hint : -1.0f;
            for (float lo = 0; within > capacity + capacity / 8 + 2;) {
              const float mid = guess > lo && guess < bound ? guess : 0.5f * (lo + bound);
              guess = -1.0f;
              if (!(mid > lo && mid < bound)) break;
              const size_t c = count_within(mid);
              if (c >= capacity)
                bound = mid, within = c;
              else
                lo = mid;
            }
            if (keys.size() < m + kCompactSlack) keys.resize(m + kCompactSlack);
            const size_t within_count = pack_within(d2, block.index.data(), m, bound, keys.data());
            const size_t selected = select_nearest(keys.data(), within_count, capacity, kSorted);
            if (within_count >= capacity) {
              hint = next_float_up(candidate_distance(keys[capacity - 1]) * 1.1f);
              // The bound already keeps every candidate within the clearance; only a k-th
              // candidate exactly on it could tie with an unscanned point of lower index.
              exact = candidate_distance(keys[capacity - 1]) < clear_sq;
            } else {
              exact = max_sq < clear_sq;
            }
            if (exact) {
              count = selected;
              for (size_t t = 0; t < count; ++t) {
                idx[t] = candidate_index(keys[t]);
                sq[t] = candidate_distance(keys[t]);
              }
            }
          }
          if (!exact) count = search_one(grid, result, q, idx.data(), sq.data());
          emit(i, idx.data(), sq.data(), count);
        }
      });
  }
  errors.rethrow();
}

// Runs a capacity-bounded search for each query of cloud b, in `order`, calling
// emit(query_index, local_indices, squared_distances, count), nearest first (in no order with
// ResultSet = NearestSetResultSet).
template <class Index, class Emit, class ResultSet = NearestWithinResultSet>
void search_cloud(const StackedCloud& queries, size_t b, const Index& index, const std::vector<uint32_t>& order,
                  size_t capacity, float max_sq, int num_threads, Emit&& emit) {
  if constexpr (std::is_same_v<Index, CellGrid>) {
    if (capacity > 0) {
      search_cells_shared<std::remove_reference_t<Emit>, ResultSet>(queries, b, index, order, capacity, max_sq,
                                                                    num_threads, emit);
      return;
    }
  }
  const int64_t begin = queries.offsets[b];
  const int64_t n = static_cast<int64_t>(order.size());
  ParallelErrors errors;
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<uint32_t> idx;
    std::vector<float> sq;
    std::optional<ResultSet> result;
    errors.run([&] {
      idx.resize(capacity);
      sq.resize(capacity);
      result.emplace(capacity, max_sq);
    });
#pragma omp for schedule(dynamic, 256)
    for (int64_t j = 0; j < n; ++j)
      errors.run([&] {
        const int64_t i = begin + order[j];
        const size_t count = search_one(index, *result, queries.point(static_cast<size_t>(i)), idx.data(), sq.data());
        emit(i, idx.data(), sq.data(), count);
      });
  }
  errors.rethrow();
}

}  // namespace detail

template <class Visit>
void for_each_neighborhood(const StackedCloud& cloud, size_t max_neighbors, double radius, int num_threads,
                           Visit&& visit) {
  // A neighbourhood never holds more than its cloud: a larger cap would only size buffers.
  max_neighbors = std::min(max_neighbors, longest_cloud(cloud));
  if (max_neighbors == 0) return;
  const float max_sq = radius > 0 ? static_cast<float>(radius * radius) : std::numeric_limits<float>::max();
  auto run = [&](size_t b, const auto& index) {
    auto emit = [&](int64_t i, const uint32_t* idx, const float*, size_t count) { visit(b, i, idx, count); };
    detail::search_cloud<std::decay_t<decltype(index)>, decltype(emit)&, NearestSetResultSet>(
        cloud, b, index, query_order(index, cloud, b, num_threads), max_neighbors, max_sq, num_threads, emit);
  };
  const SearchIndex index = radius > 0 ? build_radius_index(cloud, radius, max_neighbors, num_threads)
                                       : build_knn_index(cloud, max_neighbors, num_threads);
  for (size_t b = 0; b < cloud.num_clouds(); ++b) index.with_cloud(b, [&](const auto& i) { run(b, i); });
}

}  // namespace gcnet
