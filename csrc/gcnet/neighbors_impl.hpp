#pragma once
// Template machinery behind neighbors.hpp: one search loop for every index type.

#include <limits>
#include <type_traits>

#include "gcnet/neighbors.hpp"

namespace gcnet {
namespace detail {

// Runs a capacity-bounded search for each query of cloud b, in `order`, calling
// emit(query_index, local_indices, squared_distances, count), nearest first (in no order with
// ResultSet = NearestSetResultSet).
template <class Index, class Emit, class ResultSet = NearestWithinResultSet>
void search_cloud(const StackedCloud& queries, size_t b, const Index& index, const std::vector<uint32_t>& order,
                  size_t capacity, float max_sq, int num_threads, Emit&& emit) {
  const int64_t begin = queries.offsets[b];
  const int64_t n = static_cast<int64_t>(order.size());
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<uint32_t> idx(capacity);
    std::vector<float> sq(capacity);
    ResultSet result(capacity, max_sq);
#pragma omp for schedule(dynamic, 256)
    for (int64_t j = 0; j < n; ++j) {
      const int64_t i = begin + order[j];
      result.reset();
      index.search(result, queries.point(static_cast<size_t>(i)));
      result.finish();
      const size_t count = result.size();
      for (size_t m = 0; m < count; ++m) {
        idx[m] = result.index(m);
        sq[m] = result.sq_distance(m);
      }
      emit(i, idx.data(), sq.data(), count);
    }
  }
}

}  // namespace detail

template <class Visit>
void for_each_neighborhood(const StackedCloud& cloud, size_t max_neighbors, double radius, int num_threads,
                           Visit&& visit) {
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
