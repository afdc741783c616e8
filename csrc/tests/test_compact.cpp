// pack_within (search/candidates.hpp: AVX-512, AVX2 or plain, whichever this build targets) and
// the radius result set on it against a brute force: the keys of exactly the candidates with
// d2 <= bound, in input order, for every run length around the 8-lane blocks, with candidates
// exactly at the bound, just above it, duplicated distances, NaN and infinity; and whole
// queries of CollectWithinResultSet against the brute-force list of what it was offered.

#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "check.hpp"
#include "gcnet/search/candidates.hpp"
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
    if (u < 0.3)
      d = bound;
    else if (u < 0.45)
      d = std::nextafter(bound, 2 * bound + 1);
    else if (u < 0.5)
      d = std::numeric_limits<float>::quiet_NaN();
    else if (u < 0.55)
      d = std::numeric_limits<float>::infinity();
    else if (u < 0.6)
      d = 0.0f;
    else
      d = static_cast<float>(rng.uniform(0, 2 * bound));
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
      const size_t count = gcnet::pack_within(d2.data(), index.data(), m, bound, keys.data());
      CHECK_EQ(count, expected.size());
      bool same = count == expected.size();
      for (size_t t = 0; same && t < count; ++t) same = keys[t] == expected[t];
      CHECK(same);
    }
}

// Whole queries: runs offered to the set (and single points between them) give exactly the
// brute-force list of the offered candidates within the bound, in the order offered, whatever
// the vector held before.
void result_set_equals_brute_force() {
  gcnet_test::Random rng(11);
  for (int trial = 0; trial < 200; ++trial) {
    const float max_sq = static_cast<float>(rng.uniform(0.1, 2));
    std::vector<uint64_t> out(static_cast<size_t>(rng.uniform(0, 50)), ~uint64_t{0}), expected;  // stale contents
    gcnet::CollectWithinResultSet set(out, max_sq);
    const int runs = static_cast<int>(rng.uniform(0, 12));
    for (int r = 0; r < runs; ++r) {
      const auto m = static_cast<size_t>(rng.uniform(0, 100));
      const std::vector<float> d2 = distances(rng, m, max_sq);
      std::vector<uint32_t> index(m);
      for (size_t t = 0; t < m; ++t) index[t] = static_cast<uint32_t>(rng.uniform(0, 1e6));
      set.add_run(d2.data(), index.data(), m);
      const std::vector<uint64_t> run = brute_force(d2, index, max_sq);
      expected.insert(expected.end(), run.begin(), run.end());
      if (m > 0) {
        set.addPoint(d2[0], index[0] + 1);
        if (d2[0] <= max_sq) expected.push_back(gcnet::pack_candidate(d2[0], index[0] + 1));
      }
    }
    set.finish();
    CHECK_EQ(set.size(), expected.size());
    CHECK(out == expected);
  }
}

}  // namespace

int main() {
  RUN(pack_equals_brute_force);
  RUN(result_set_equals_brute_force);
  return gcnet_test::finish();
}
