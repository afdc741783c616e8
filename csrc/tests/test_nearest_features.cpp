// The descriptor nearest-neighbour search (gcnet::nearest_features: a GEMM-form screen, then an
// exact recompute of the few candidates) against the search it replaced, kept here as the oracle:
// a brute force over every ref of sum_d (q_d - r_d)^2 in SIMD lanes, ties to the lower index.
// Both are compiled with -ffp-contract=fast (CMakeLists.txt), as the core's search is, and must
// agree bit for bit, index and float squared distance, on random and adversarial inputs: exact
// ties, duplicated refs (a query's candidates overflow), distances a few ulps apart, large and
// tiny magnitudes, rows of very different norms, sizes off the tile shapes, 1 to 100 dimensions,
// and values outside the screen's bound (inf, NaN, beyond 2^44: the exact scan answers).

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <cstdio>
#include <string>
#include <utility>
#include <vector>

#include "check.hpp"
#include "gcnet/registration/feature_match.hpp"
#include "random_data.hpp"

namespace oracle {

// ---- The search as it was before the screen (feature_match.cpp at d974ff3), verbatim but for
// ---- its name and the error plumbing.

// Tile shapes of the brute-force search. Refs are packed transposed (dim x lanes) so one
// SIMD register holds one dimension of kLanes refs; a tile of kTile queries x kTileGroups
// groups of kLanes refs keeps its running sums in registers; a chunk of kChunk refs (dim x
// kChunk floats) stays in L2 while every query tile of a block streams over it. AVX-512 has
// 32 vector registers, room for a tile of 8 x 2 registers of sums; others keep 4 x 1.
constexpr size_t kLanes = 16;
#if defined(__AVX512F__)
constexpr size_t kTile = 8;
constexpr size_t kTileGroups = 2;
#else
constexpr size_t kTile = 4;
constexpr size_t kTileGroups = 1;
#endif
constexpr size_t kChunk = 512;
constexpr size_t kQueryBlock = 64;

// kLanes floats (ints) in one value: GCC/Clang vector extensions compile the arithmetic on
// it to the widest SIMD registers the target has (one AVX-512 register, two AVX ones, ...)
// and keep a tile's sums in registers, which plain loops over arrays did not.
using Lanes = float __attribute__((vector_size(kLanes * sizeof(float))));
using LaneInts = int32_t __attribute__((vector_size(kLanes * sizeof(int32_t))));

inline Lanes load_lanes(const float* p) {
  Lanes v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

// Per lane, the first (lowest) ref group at the smallest distance so far.
struct LaneBest {
  Lanes value;
  LaneInts group;
  void reset() {
    for (size_t l = 0; l < kLanes; ++l) value[l] = std::numeric_limits<float>::infinity(), group[l] = 0;
  }
  void fold(Lanes distance, int32_t g) {
    const LaneInts better = distance < value;  // padding lanes are NaN: never better
    value = better ? distance : value;
    group = better ? LaneInts{} + g : group;
  }
  // The best over the lanes; among equal distances the lowest ref index.
  std::pair<float, int64_t> reduce() const {
    float v = value[0];
    int64_t i = static_cast<int64_t>(group[0]) * kLanes;
    for (size_t l = 1; l < kLanes; ++l) {
      const int64_t j = static_cast<int64_t>(group[l]) * kLanes + static_cast<int64_t>(l);
      if (value[l] < v || (value[l] == v && j < i)) v = value[l], i = j;
    }
    return {v, i};
  }
};

// Squared distances of Rows queries q to the kLanes refs of each of Groups consecutive
// groups from g (packed dim x kLanes, group after group), folded into the first `rows` lane
// bests. Rows x Groups sums stay in registers, so each loaded ref and each query value serve
// several independent sums (one chain per sum would wait on the adder's latency). Each
// distance is a plain sum of squares in dimension order, so equal refs score exactly alike and
// the lower index wins the tie.
template <size_t Rows, size_t Groups>
void scan_groups(const float* const* q, size_t rows, const float* packed, size_t dim, int32_t g, LaneBest* best) {
  Lanes sum[Rows][Groups] = {};
  const float* group = packed;
  for (size_t d = 0; d < dim; ++d, group += kLanes) {
    Lanes r[Groups];
#pragma GCC unroll 8
    for (size_t j = 0; j < Groups; ++j) r[j] = load_lanes(group + j * dim * kLanes);
#pragma GCC unroll 8
    for (size_t t = 0; t < Rows; ++t) {
      const float value = q[t][d];
#pragma GCC unroll 8
      for (size_t j = 0; j < Groups; ++j) {
        const Lanes diff = value - r[j];
        sum[t][j] += diff * diff;
      }
    }
  }
  for (size_t t = 0; t < rows; ++t)
    for (size_t j = 0; j < Groups; ++j) best[t].fold(sum[t][j], g + static_cast<int32_t>(j));
}

void old_nearest_features(const float* queries, size_t n, const float* refs, size_t m, size_t dim, int64_t* nearest,
                          float* sq_distance, int num_threads) {
  if (n == 0) return;
  // Refs transposed in groups of kLanes; the last group is padded with NaN.
  const size_t groups = (m + kLanes - 1) / kLanes;
  std::vector<float> packed(groups * dim * kLanes, std::numeric_limits<float>::quiet_NaN());
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t g = 0; g < static_cast<int64_t>(groups); ++g)
    for (size_t l = 0; l < kLanes && g * kLanes + l < m; ++l)
      for (size_t d = 0; d < dim; ++d) packed[(g * dim + d) * kLanes + l] = refs[(g * kLanes + l) * dim + d];

  const int64_t blocks = static_cast<int64_t>((n + kQueryBlock - 1) / kQueryBlock);
  const size_t groups_per_chunk = kChunk / kLanes;
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<LaneBest> best;
    best.resize(kQueryBlock);
#pragma omp for schedule(dynamic, 1)
    for (int64_t qb = 0; qb < blocks; ++qb) {
      const size_t q0 = static_cast<size_t>(qb) * kQueryBlock;
      const size_t qn = std::min(kQueryBlock, n - q0);
      for (size_t i = 0; i < qn; ++i) best[i].reset();
      for (size_t g0 = 0; g0 < groups; g0 += groups_per_chunk) {
        const size_t g1 = std::min(groups, g0 + groups_per_chunk);
        for (size_t t0 = 0; t0 < qn; t0 += kTile) {
          const size_t rows = std::min(kTile, qn - t0);
          const float* q[kTile];
          for (size_t t = 0; t < kTile; ++t) q[t] = queries + (q0 + t0 + std::min(t, rows - 1)) * dim;
          size_t g = g0;
          for (; g + kTileGroups <= g1; g += kTileGroups)
            scan_groups<kTile, kTileGroups>(q, rows, packed.data() + g * dim * kLanes, dim, static_cast<int32_t>(g),
                                            best.data() + t0);
          for (; g < g1; ++g)
            scan_groups<kTile, 1>(q, rows, packed.data() + g * dim * kLanes, dim, static_cast<int32_t>(g),
                                  best.data() + t0);
        }
      }
      for (size_t i = 0; i < qn; ++i) {
        const auto [value, index] = best[i].reduce();
        nearest[q0 + i] = index;
        if (sq_distance) sq_distance[q0 + i] = value;
      }
    }
  }
}

}  // namespace oracle

namespace {

using Matrix = std::vector<float>;

// Runs both searches and counts the queries whose index or squared-distance bits differ.
size_t mismatches(const Matrix& q, size_t n, const Matrix& r, size_t m, size_t dim, int threads,
                  const std::string& what) {
  std::vector<int64_t> want(n), got(n);
  std::vector<float> want_sq(n), got_sq(n);
  oracle::old_nearest_features(q.data(), n, r.data(), m, dim, want.data(), want_sq.data(), 1);
  gcnet::nearest_features(q.data(), n, r.data(), m, dim, got.data(), got_sq.data(), threads);
  size_t bad = 0;
  for (size_t i = 0; i < n; ++i)
    if (want[i] != got[i] || std::memcmp(&want_sq[i], &got_sq[i], sizeof(float)) != 0) {
      if (bad++ < 3)
        std::fprintf(stderr, "%s: query %zu: index %lld vs %lld, sq %.9g vs %.9g\n", what.c_str(), i,
                     static_cast<long long>(got[i]), static_cast<long long>(want[i]), got_sq[i], want_sq[i]);
    }
  return bad;
}

Matrix uniform(gcnet_test::Random& rng, size_t rows, size_t dim, double lo, double hi) {
  Matrix x(rows * dim);
  for (float& v : x) v = static_cast<float>(rng.uniform(lo, hi));
  return x;
}

// FPFH-like rows: 3 histograms of dim / 3 bins, each summing to 100, mostly sparse.
Matrix histograms(gcnet_test::Random& rng, size_t rows, size_t dim) {
  Matrix x(rows * dim, 0.0f);
  const size_t bins = dim / 3;
  for (size_t i = 0; i < rows; ++i)
    for (size_t h = 0; h < 3; ++h) {
      double total = 0;
      std::vector<double> w(bins);
      for (double& v : w) v = std::pow(rng.uniform(), 4.0), total += v;
      for (size_t b = 0; b < bins; ++b) x[i * dim + h * bins + b] = static_cast<float>(100.0 * w[b] / total);
    }
  return x;
}

void check_case(const Matrix& q, size_t n, const Matrix& r, size_t m, size_t dim, const std::string& what) {
  for (const int threads : {1, 2}) {
    const size_t bad = mismatches(q, n, r, m, dim, threads, what);
    gcnet_test::report(bad == 0, what.c_str(), __FILE__, __LINE__,
                       std::to_string(bad) + " of " + std::to_string(n) + " queries differ at " +
                           std::to_string(threads) + " threads");
  }
}

void random_sizes_and_dimensions() {
  gcnet_test::Random rng(1);
  const size_t shapes[][3] = {{1, 1, 1},    {7, 5, 1},    {100, 37, 3},   {97, 1000, 33}, {500, 333, 100},
                              {13, 17, 13}, {200, 16, 2}, {191, 191, 33}, {1, 4000, 33},  {3000, 1, 7}};
  for (const auto& s : shapes) {
    const Matrix q = uniform(rng, s[0], s[2], -1, 1), r = uniform(rng, s[1], s[2], -1, 1);
    check_case(q, s[0], r, s[1], s[2],
               "uniform " + std::to_string(s[0]) + "x" + std::to_string(s[1]) + "x" + std::to_string(s[2]));
  }
}

void fpfh_like_descriptors() {
  gcnet_test::Random rng(2);
  const Matrix q = histograms(rng, 2000, 33), r = histograms(rng, 1500, 33);
  check_case(q, 2000, r, 1500, 33, "fpfh-like");
  // Queries that are (near) copies of refs: distance 0 and near-0 winners.
  Matrix copies(r.begin(), r.begin() + 300 * 33);
  for (size_t i = 0; i < copies.size(); i += 7) copies[i] = std::nextafter(copies[i], 1e9f);
  check_case(copies, 300, r, 1500, 33, "fpfh-like copies");
}

void exact_ties_and_duplicates() {
  gcnet_test::Random rng(3);
  // Small integers: many refs at exactly the same distance (ties to the lower index).
  for (const size_t dim : {1, 2, 5, 33}) {
    Matrix q = uniform(rng, 300, dim, -3, 3), r = uniform(rng, 700, dim, -3, 3);
    for (float& v : q) v = std::round(v);
    for (float& v : r) v = std::round(v);
    check_case(q, 300, r, 700, dim, "integers dim " + std::to_string(dim));
  }
  // 3 distinct refs, each repeated 60 times: more near-ties than a query's candidate buffer.
  const size_t dim = 33;
  const Matrix base = uniform(rng, 3, dim, 0, 1);
  Matrix r;
  for (size_t k = 0; k < 180; ++k) r.insert(r.end(), base.begin() + (k % 3) * dim, base.begin() + (k % 3 + 1) * dim);
  const Matrix q = uniform(rng, 100, dim, 0, 1);
  check_case(q, 100, r, 180, dim, "duplicated refs");
  // Every ref the same: every query's answer is ref 0.
  Matrix same;
  for (size_t k = 0; k < 1000; ++k) same.insert(same.end(), base.begin(), base.begin() + dim);
  check_case(q, 100, same, 1000, dim, "identical refs");
}

void near_equal_distances() {
  gcnet_test::Random rng(4);
  // Refs a few ulps apart around a centre, queries near it: the exact distances differ in the
  // last bits, where the screen's rounding is far coarser; only the exact recompute can tell.
  for (const size_t dim : {1, 4, 33, 100}) {
    const Matrix centre = uniform(rng, 1, dim, 0.5, 1.0);
    Matrix r;
    for (size_t k = 0; k < 257; ++k)
      for (size_t d = 0; d < dim; ++d) {
        float v = centre[d];
        const int steps = static_cast<int>(rng.uniform(-8, 8));
        for (int s = 0; s < std::abs(steps); ++s) v = std::nextafter(v, steps > 0 ? 2.0f : 0.0f);
        r.push_back(v);
      }
    Matrix q;
    for (size_t k = 0; k < 64; ++k)
      for (size_t d = 0; d < dim; ++d) q.push_back(centre[d] + static_cast<float>(rng.uniform(-1e-6, 1e-6)));
    check_case(q, 64, r, 257, dim, "ulp-spaced refs dim " + std::to_string(dim));
  }
}

void large_and_tiny_magnitudes() {
  gcnet_test::Random rng(5);
  for (const double scale : {0x1p40, 0x1p-40, 0x1p-60, 1e-20}) {
    Matrix q = uniform(rng, 150, 33, -1, 1), r = uniform(rng, 400, 33, -1, 1);
    for (float& v : q) v = static_cast<float>(v * scale);
    for (float& v : r) v = static_cast<float>(v * scale);
    check_case(q, 150, r, 400, 33, "scale " + std::to_string(scale));
  }
  // Rows of very different norms in one set, zero rows, and queries at the origin.
  Matrix r = uniform(rng, 500, 33, -1, 1), q = uniform(rng, 120, 33, -1, 1);
  for (size_t i = 0; i < 500; ++i)
    for (size_t d = 0; d < 33; ++d)
      r[i * 33 + d] *= static_cast<float>(std::pow(2.0, static_cast<double>(i % 41) - 20));
  std::fill(r.begin() + 33 * 10, r.begin() + 33 * 11, 0.0f);
  std::fill(q.begin(), q.begin() + 33 * 5, 0.0f);
  check_case(q, 120, r, 500, 33, "mixed norms");
}

void values_outside_the_screen() {
  gcnet_test::Random rng(6);
  Matrix q = uniform(rng, 40, 9, -1, 1), r = uniform(rng, 70, 9, -1, 1);
  r[5 * 9 + 2] = 0x1p50f;  // beyond the screen's bound
  check_case(q, 40, r, 70, 9, "huge value");
  r[9 * 9] = std::numeric_limits<float>::infinity();
  r[11 * 9 + 3] = std::numeric_limits<float>::quiet_NaN();
  q[2 * 9 + 1] = std::numeric_limits<float>::quiet_NaN();
  check_case(q, 40, r, 70, 9, "inf and NaN");
}

}  // namespace

int main() {
  gcnet_test::run("random_sizes_and_dimensions", random_sizes_and_dimensions);
  gcnet_test::run("fpfh_like_descriptors", fpfh_like_descriptors);
  gcnet_test::run("exact_ties_and_duplicates", exact_ties_and_duplicates);
  gcnet_test::run("near_equal_distances", near_equal_distances);
  gcnet_test::run("large_and_tiny_magnitudes", large_and_tiny_magnitudes);
  gcnet_test::run("values_outside_the_screen", values_outside_the_screen);
  return gcnet_test::finish();
}
