// Radius and k-nearest searches against a brute force over every support of the query's own
// cloud, in float32 on the re-centred coordinates as the kernels compute (nearest first, ties
// by index): on a dense cloud (a cell grid answers) and on one with far outliers (too sparse
// for a grid: a k-d tree answers), in a batch of two clouds.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <utility>
#include <vector>

#include "check.hpp"
#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/search/neighbors.hpp"
#include "random_data.hpp"

namespace {

struct Batch {
  gcnet::StackedCloud supports, queries;
};

// Two clouds; `sparse` adds far outliers to the first, so its grid would be too large.
Batch make_batch(uint64_t seed, bool sparse) {
  gcnet_test::Random rng(seed);
  const size_t n0 = 4000, n1 = 2500, q0 = 500, q1 = 300;
  std::vector<float> s = rng.box(n0 + n1, 1.0, 1.0, 0.2), q = rng.box(q0 + q1, 1.2, 1.2, 0.3);
  if (sparse)
    for (size_t i = 0; i < n0; i += 97) s[3 * i] += 5e4f, s[3 * i + 1] -= 3e4f;
  for (size_t i = n0; i < n0 + n1; ++i) s[3 * i] += 10.0f;  // the second cloud elsewhere
  for (size_t i = q0; i < q0 + q1; ++i) q[3 * i] += 10.0f;
  Batch batch;
  batch.supports = gcnet::make_stacked_cloud(s.data(), {0, int64_t(n0), int64_t(n0 + n1)}, "supports", 2);
  batch.queries =
      gcnet::make_stacked_cloud(q.data(), {0, int64_t(q0), int64_t(q0 + q1)}, "queries", 2, &batch.supports.centres);
  return batch;
}

// The supports of query i's cloud within squared distance max_sq, nearest first (ties by
// index), at most `keep` of them when keep > 0: squared distances in float32 from the stored
// re-centred coordinates, as the kernels compute them.
std::vector<int32_t> brute_force(const Batch& batch, size_t b, size_t i, float max_sq, size_t keep) {
  std::vector<std::pair<float, int32_t>> found;
  const float* q = batch.queries.point(i);
  for (int64_t j = batch.supports.offsets[b]; j < batch.supports.offsets[b + 1]; ++j) {
    const float* p = batch.supports.point(static_cast<size_t>(j));
    const float dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
    const float sq = dx * dx + dy * dy + dz * dz;
    if (sq <= max_sq) found.emplace_back(sq, static_cast<int32_t>(j));
  }
  const size_t kept = keep > 0 ? std::min(keep, found.size()) : found.size();
  std::partial_sort(found.begin(), found.begin() + static_cast<std::ptrdiff_t>(kept), found.end());
  std::vector<int32_t> indices(kept);
  for (size_t m = 0; m < kept; ++m) indices[m] = found[m].second;
  return indices;
}

// Counts the rows of `lists` that differ from the brute force (cut to `radius` when > 0, to
// `keep` entries when > 0).
size_t mismatched_rows(const Batch& batch, const gcnet::NeighborLists& lists, double radius, size_t keep) {
  const float max_sq = radius > 0 ? static_cast<float>(radius * radius) : std::numeric_limits<float>::max();
  const auto pad = static_cast<int32_t>(batch.supports.size());
  size_t bad = 0;
  for (size_t b = 0; b < batch.queries.num_clouds(); ++b)
    for (int64_t i = batch.queries.offsets[b]; i < batch.queries.offsets[b + 1]; ++i) {
      std::vector<int32_t> expected = brute_force(batch, b, static_cast<size_t>(i), max_sq, keep);
      expected.resize(lists.k, pad);
      const int32_t* row = lists.indices.data() + static_cast<size_t>(i) * lists.k;
      bad += !std::equal(expected.begin(), expected.end(), row);
    }
  return bad;
}

void radius_search_matches_brute_force() {
  for (const bool sparse : {false, true}) {
    const Batch batch = make_batch(sparse ? 22 : 21, sparse);
    for (const double radius : {0.03, 0.08})
      for (const int64_t cap : {int64_t{0}, int64_t{16}}) {
        const gcnet::SearchIndex index = gcnet::build_radius_index(batch.supports, radius, static_cast<size_t>(cap), 2);
        CHECK_EQ(index.grids[0] == nullptr, sparse);  // the path this case is meant to take
        const auto lists = gcnet::radius_neighbors(batch.queries, batch.supports, index, radius, cap, true, 2);
        if (cap > 0) CHECK_EQ(lists.k, static_cast<size_t>(cap));
        CHECK_EQ(mismatched_rows(batch, lists, radius, static_cast<size_t>(cap)), size_t{0});
        bool distances_ok = true;  // Euclidean, +inf in the padding
        for (size_t e = 0; e < lists.indices.size(); ++e) {
          const size_t i = e / lists.k;
          const int32_t j = lists.indices[e];
          if (j == static_cast<int32_t>(batch.supports.size())) {
            distances_ok = distances_ok && std::isinf(lists.distances[e]);
            continue;
          }
          const float* p = batch.supports.point(static_cast<size_t>(j));
          const float* q = batch.queries.point(i);
          const float dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
          distances_ok = distances_ok && lists.distances[e] == std::sqrt(dx * dx + dy * dy + dz * dz);
        }
        CHECK(distances_ok);
      }
  }
}

void knn_matches_brute_force() {
  for (const bool sparse : {false, true}) {
    const Batch batch = make_batch(sparse ? 24 : 23, sparse);
    for (const size_t k : {size_t{1}, size_t{7}, size_t{40}}) {
      const gcnet::SearchIndex index = gcnet::build_knn_index(batch.supports, k, 2);
      const auto lists = gcnet::knn(batch.queries, batch.supports, index, k, 2);
      CHECK_EQ(lists.k, k);
      CHECK_EQ(mismatched_rows(batch, lists, 0, k), size_t{0});
      // The same lists at another thread count.
      const auto one = gcnet::knn(batch.queries, batch.supports, index, k, 1);
      CHECK(one.indices == lists.indices && one.distances == lists.distances);
    }
  }
}

void bad_arguments_are_refused() {
  const Batch batch = make_batch(25, false);
  const gcnet::SearchIndex index = gcnet::build_knn_index(batch.supports, 4, 2);
  bool threw = false;
  try {
    gcnet::knn(batch.queries, batch.supports, index, 100000, 2);  // more than the supports
  } catch (const std::invalid_argument&) { threw = true; }
  CHECK(threw);
}

}  // namespace

int main() {
  RUN(radius_search_matches_brute_force);
  RUN(knn_matches_brute_force);
  RUN(bad_arguments_are_refused);
  return gcnet_test::finish();
}
