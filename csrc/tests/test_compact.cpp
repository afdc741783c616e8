// pack_within_fast and the radius result set on it (search/compact_avx2.hpp) against a brute
// force: the keys of exactly the candidates with d2 <= bound, in input order, for every run
// length around the 8-lane blocks, with candidates exactly at the bound, just above it,
// duplicated distances, NaN and infinity; and the set's lists against CollectWithinResultSet's.

#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "check.hpp"
#include "gcnet/search/compact_avx2.hpp"
#include "gcnet/search/result_sets.hpp"
#include "random_data.hpp"

namespace {

std::vector<uint64_t> brute_force(const std::vector<float>& d2, const std::vector<uint32_t>& index, float bound) {
  std::vector<uint64_t> keys;
  for (size_t t = 0; t < d2.size(); ++t)
    if (d2[t] <= bound) keys.push_back(gcnet::pack_candidate(d2[t], index[t]));
  return keys;
}

// Distances drawn around the bound: a third exactly on it, some the next float above it, some
// far inside, the odd NaN and infinity.
std::vector<float> distances(gcnet_test::Random& rng, size_t m, float bound) {
  std::vector<float> d2(m);
  for (float& d : d2) {
    const double u = rng.uniform();
    if (u < 0.3) d = bound;
    else if (u < 0.45) d = std::nextafter(bound, 2 * bound + 1);
    else if (u < 0.5) d = std::numeric_limits<float>::quiet_NaN();
    else if (u < 0.55) d = std::numeric_limits<float>::infinity();
    else if (u < 0.6) d = 0.0f;
    else d = static_cast<float>(rng.uniform(0, 2 * bound));
  }
  return d2;
}

void pack_equals_brute_force() {
  gcnet_test::Random rng(7);
  for (size_t m = 0; m <= 70; ++m)
    for (int trial = 0; trial < 20; ++trial) {
      const float bound = trial == 0 ? 0.0f : static_cast<float>(rng.uniform(0.01, 4));
      const std::vector<float> d2 = distances(rng, m, bound);
      std::vector<uint32_t> index(m);
      for (size_t t = 0; t < m; ++t) index[t] = static_cast<uint32_t>(rng.uniform(0, 4e9));
      const std::vector<uint64_t> expected = brute_force(d2, index, bound);
      std::vector<uint64_t> keys(m + gcnet::kCompactSlack, ~uint64_t{0});
      const size_t count = gcnet::pack_within_fast(d2.data(), index.data(), m, bound, keys.data());
      CHECK_EQ(count, expected.size());
      bool same = count == expected.size();
      for (size_t t = 0; same && t < count; ++t) same = keys[t] == expected[t];
      CHECK(same);
    }
}

// Whole-query equivalence: the same runs offered to both result sets (and single points
// between them) give the same list.
void result_set_equals_collect_within() {
  gcnet_test::Random rng(11);
  for (int trial = 0; trial < 200; ++trial) {
    const float max_sq = static_cast<float>(rng.uniform(0.1, 2));
    std::vector<uint64_t> fast_out(static_cast<size_t>(rng.uniform(0, 50))), ref_out;  // fast_out: stale contents
    gcnet::CollectWithinFastResultSet fast(fast_out, max_sq);
    gcnet::CollectWithinResultSet ref(ref_out, max_sq);
    const int runs = static_cast<int>(rng.uniform(0, 12));
    for (int r = 0; r < runs; ++r) {
      const auto m = static_cast<size_t>(rng.uniform(0, 100));
      const std::vector<float> d2 = distances(rng, m, max_sq);
      std::vector<uint32_t> index(m);
      for (size_t t = 0; t < m; ++t) index[t] = static_cast<uint32_t>(rng.uniform(0, 1e6));
      fast.add_run(d2.data(), index.data(), m);
      ref.add_run(d2.data(), index.data(), m);
      if (m > 0) {
        fast.addPoint(d2[0], index[0] + 1);
        ref.addPoint(d2[0], index[0] + 1);
      }
    }
    fast.finish();
    ref.finish();
    CHECK_EQ(fast.size(), ref.size());
    CHECK(fast_out == ref_out);
  }
}

}  // namespace

int main() {
  RUN(pack_equals_brute_force);
  RUN(result_set_equals_collect_within);
  return gcnet_test::finish();
}
