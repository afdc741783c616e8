#include "gcnet/registration/feature_match.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"

namespace gcnet {
namespace {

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

}  // namespace

void nearest_features(const float* queries, size_t n, const float* refs, size_t m, size_t dim, int64_t* nearest,
                      float* sq_distance, int num_threads) {
  require(m > 0 || n == 0, "cannot match features against an empty set");
  require(m / kLanes < static_cast<size_t>(std::numeric_limits<int32_t>::max()), "too many reference features");
  if (n == 0) return;
  // Refs transposed in groups of kLanes; the last group is padded with NaN.
  const size_t groups = (m + kLanes - 1) / kLanes;
  std::vector<float> packed(groups * dim * kLanes, std::numeric_limits<float>::quiet_NaN());
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t g = 0; g < static_cast<int64_t>(groups); ++g)
    for (size_t l = 0; l < kLanes && g * kLanes + l < m; ++l)
      for (size_t d = 0; d < dim; ++d)
        packed[(g * dim + d) * kLanes + l] = refs[(g * kLanes + l) * dim + d];

  const int64_t blocks = static_cast<int64_t>((n + kQueryBlock - 1) / kQueryBlock);
  const size_t groups_per_chunk = kChunk / kLanes;
  ParallelErrors errors;
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<LaneBest> best;
    errors.run([&] { best.resize(kQueryBlock); });
#pragma omp for schedule(dynamic, 1)
    for (int64_t qb = 0; qb < blocks; ++qb) {
      if (errors.failed()) continue;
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
            scan_groups<kTile, 1>(q, rows, packed.data() + g * dim * kLanes, dim, static_cast<int32_t>(g), best.data() + t0);
        }
      }
      for (size_t i = 0; i < qn; ++i) {
        const auto [value, index] = best[i].reduce();
        nearest[q0 + i] = index;
        if (sq_distance) sq_distance[q0 + i] = value;
      }
    }
  }
  errors.rethrow();  // only the scratch allocation can fail: the scan itself allocates nothing
}

VotingResult consistent_voting(const std::vector<FeatureLevel>& levels, size_t num_source, size_t num_target,
                               const float* target_points, double distance, int num_threads) {
  require(levels.size() >= 2, "consistent voting needs at least 2 feature levels, got " +
                                  std::to_string(levels.size()));
  require(std::isfinite(distance) && distance > 0, "distance must be a positive finite number");
  const size_t L = levels.size();
  const float limit_sq = static_cast<float>(distance * distance);
  auto agree = [&](int64_t a, int64_t b) {
    const float* p = target_points + 3 * a;
    const float* q = target_points + 3 * b;
    const float dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
    return dx * dx + dy * dy + dz * dz < limit_sq;
  };
  std::vector<std::vector<int64_t>> match(L, std::vector<int64_t>(num_source, -1));
  for (size_t l = 0; l < 2; ++l)
    nearest_features(levels[l].source, num_source, levels[l].target, num_target, levels[l].dim, match[l].data(),
                     nullptr, num_threads);
  // A source point that the first two levels already agree on is fixed by the first level
  // whatever the later levels say, so later levels search only for the others.
  std::vector<int64_t> open;
  for (size_t i = 0; i < num_source; ++i)
    if (!agree(match[0][i], match[1][i])) open.push_back(static_cast<int64_t>(i));
  std::vector<float> queries;
  std::vector<int64_t> found(open.size());
  for (size_t l = 2; l < L; ++l) {
    const size_t dim = levels[l].dim;
    queries.resize(open.size() * dim);
    for (size_t k = 0; k < open.size(); ++k)
      std::memcpy(queries.data() + k * dim, levels[l].source + open[k] * dim, dim * sizeof(float));
    nearest_features(queries.data(), open.size(), levels[l].target, num_target, dim, found.data(), nullptr,
                     num_threads);
    for (size_t k = 0; k < open.size(); ++k) match[l][open[k]] = found[k];
  }
  VotingResult out;
  for (size_t i = 0; i < num_source; ++i) {
    for (size_t a = 0; a + 1 < L; ++a) {
      bool fixed = false;
      for (size_t b = a + 1; b < L && !fixed && match[b][i] >= 0; ++b) fixed = agree(match[a][i], match[b][i]);
      if (fixed) {
        out.source.push_back(static_cast<int64_t>(i));
        out.target.push_back(match[a][i]);
        out.level.push_back(static_cast<int32_t>(a));
        break;
      }
    }
  }
  return out;
}

}  // namespace gcnet
