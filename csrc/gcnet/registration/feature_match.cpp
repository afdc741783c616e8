#include "gcnet/registration/feature_match.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

#if defined(__AVX2__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"

namespace gcnet {
namespace {

// The search screens every (query, ref) pair with the GEMM form |q|^2 + |r|^2 - 2 q.r (one
// fused multiply-add per term, the sums of a register tile kept in registers), keeps per query
// the few refs that a rigorous rounding bound cannot rule out, and recomputes those exactly as
// the distance is defined: sum over d of (q_d - r_d)^2 in dimension order (compiled with
// -ffp-contract=fast, as the search always was, so each term is one fma where the CPU has it).
// The answer is the candidate of smallest exact distance, ties to the lower index: the same
// index and the same float as a brute force of the exact form.
//
// Refs are packed transposed in groups of kLanes (dim x kLanes floats a group), so one SIMD
// load holds one dimension of kLanes refs. A tile of kRows queries x kGroups groups keeps its
// kRows * kGroups * kLanes dot products in registers: 6 x 16 = 12 ymm sums with AVX2 (16
// registers), 12 x 32 = 24 zmm sums with AVX-512 (32 registers), 2 x 16 = 8 xmm sums in the
// portable SSE2 build. A chunk of refs (~96 KiB packed) stays in L2 while every tile of a
// query block streams over it.
constexpr size_t kLanes = 16;
#if defined(GCNET_NN_TILE_ROWS) && defined(GCNET_NN_TILE_GROUPS)
// Tests only (csrc/tests): another target's tile shape, run through the generic tile here.
constexpr size_t kRows = GCNET_NN_TILE_ROWS;
constexpr size_t kGroups = GCNET_NN_TILE_GROUPS;
#elif defined(__AVX512F__)
constexpr size_t kRows = 12;
constexpr size_t kGroups = 2;
#elif defined(__AVX2__)
constexpr size_t kRows = 6;
constexpr size_t kGroups = 1;
#else
constexpr size_t kRows = 2;
constexpr size_t kGroups = 1;
#endif
constexpr size_t kBlock = 16 * kRows;      // queries of one parallel work item
constexpr size_t kChunkBytes = 96 * 1024;  // packed refs scanned by a block at a time
constexpr size_t kCapacity = 32;           // candidates kept per query before it falls back

// kLanes floats (ints) in one value: GCC/Clang vector extensions compile the arithmetic on it
// to the widest SIMD registers of the target (one AVX-512 register, two AVX ones, ...).
using Lanes = float __attribute__((vector_size(kLanes * sizeof(float))));
using LaneInts = int32_t __attribute__((vector_size(kLanes * sizeof(int32_t))));

inline Lanes load_lanes(const float* p) {
  Lanes v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

inline bool any_set(LaneInts m) {
#if defined(__AVX512F__)
  __m512i v;
  std::memcpy(&v, &m, sizeof v);
  return _mm512_test_epi32_mask(v, v) != 0;
#elif defined(__AVX2__)
  __m256i a, b;
  std::memcpy(&a, &m, sizeof a);
  std::memcpy(&b, reinterpret_cast<const char*>(&m) + sizeof a, sizeof b);
  const __m256i o = _mm256_or_si256(a, b);
  return !_mm256_testz_si256(o, o);
#else
  int32_t any = 0;
  for (size_t l = 0; l < kLanes; ++l) any |= m[l];
  return any != 0;
#endif
}

// The exact squared distance, the definition every answer is held to: the search always summed
// (q_d - r_d)^2 in dimension order with -ffp-contract=fast, i.e. one fma per term where the CPU
// has one (__FP_FAST_FMAF), a product then a sum where it has not. Spelled out, since GCC would
// otherwise vectorise this loop as separate products and an in-order sum, which rounds apart.
inline float exact_sq_distance(const float* q, const float* r, size_t dim) {
  float sum = 0.0f;
  for (size_t d = 0; d < dim; ++d) {
    const float diff = q[d] - r[d];
#if defined(__FP_FAST_FMAF)
    sum = std::fma(diff, diff, sum);
#else
    sum = sum + diff * diff;
#endif
  }
  return sum;
}

// The exact scan of all refs for one query (smallest exact distance, ties to the lower index,
// NaN never better): for inputs outside the screen's bound and for a query whose candidates
// overflowed.
std::pair<float, int64_t> exact_scan(const float* q, const float* refs, size_t m, size_t dim) {
  float best = std::numeric_limits<float>::infinity();
  int64_t index = 0;
  for (size_t r = 0; r < m; ++r) {
    const float e = exact_sq_distance(q, refs + r * dim, dim);
    if (e < best) best = e, index = static_cast<int64_t>(r);
  }
  return {best, index};
}

// THE BOUND. u = 2^-24, k = dim, gamma_j = j u / (1 - j u). The screen sees the rows less a common
// vector mu (the refs' mean): q' = fl(q - mu), r' = fl(r - mu); nq = |q'|^2, nr = |r'|^2 (exact reals
// of those floats), p = q'.r', t' = |q' - r'|^2 = nq + nr - 2p, and t = |q - r|^2 the true distance.
// For finite inputs whose squares and sums stay in float range (checked: |x| <= 2^44, k <= 2^16),
// and ignoring underflow for now:
//  * Centring: each coordinate of q' - r' is off that of q - r by <= u (|q_d - mu_d| + |r_d - mu_d|),
//    so |t' - t| <= 2u |b| |q - r| + u^2 |b|^2 with |b|, |q - r| <= (1 + u)(|q'| + |r'|): <= 5u (nq + nr).
//  * e(r), the exact form above (on the original rows): each diff carries (1 + d), |d| <= u, its
//    square (1 + d)^2, the k-term recursive sum (fused or not) gamma_k, so |e - t| <= gamma_{k+2} t,
//    and t <= (|q - mu| + |r - mu|)^2 <= 2 (1 + u)^2 (nq + nr).
//  * The screen: norms in double, L = float(nr (1 - c)), U = float(nr (1 + c)) (error <= 2u nr);
//    the float dot p^ has |p^ - p| <= gamma_k sum |q'_d r'_d| <= gamma_k (nq + nr) / 2; lo = fl(L - 2p^)
//    and hi = fl(U - 2p^) round once more, by <= u |L - 2p^| <= 3u (nq + nr). So with e1 = gamma_k + 5u,
//    lo = t' - nq - c nr + E_lo, hi = t' - nq + c nr + E_hi, |E_lo|, |E_hi| <= e1 (nq + nr).
//  * Per query s = float(2c nq (1 + 2^-20)) + sigma >= 2c nq, and the threshold thr = fl(hi(r*) + s)
//    >= hi(r*) + s - 4u (nq + nr*) for any ref r* (|hi + s| <= 4 (nq + nr*)).
// Let w be the answer: e(w) <= e(r*) for every r*, so t(w) <= t(r*) + 2 gamma_{k+2} (1 + u)^2 (2 nq + nw + nr*)
// and, with e2 = 2 gamma_{k+2} (1 + u)^2 + 5u for that and the two centring errors,
//    lo(w) <= t'(w) - nq - c nw + e1 (nq + nw)
//          <= t'(r*) - nq - c nw + e1 (nq + nw) + e2 (2 nq + nw + nr*)
//          <= hi(r*) - c (nw + nr*) + (e1 + e2) (2 nq + nw + nr*),
// which is <= thr(r*) as soon as c >= e1 + e2 + 4u ~ (3k + 18) u. We take c = 2 (3k + 24) u, more than
// twice that: the spare absorbs the first-order slack above ((1 + c) factors, gamma's denominators)
// and, with sigma = (16 k + 64) 2^-149, underflow (each of the < 8k + 8 roundings on the way is off by
// at most 2^-150 absolutely when its result is subnormal; a subnormal difference is exact). So the
// answer is never screened out when a ref is kept iff lo(r) <= the minimum over the refs seen so far
// of fl(hi + s): a running minimum only decreases, so a ref dropped early is dropped by the final
// threshold too, and only a kept ref can lower the threshold (hi >= lo). For k = 33, c ~ 1.5e-5 and,
// the rows centred, the window is a small fraction of the distances: ~1-2 candidates per query.
struct Bound {
  double c;
  float sigma;
  explicit Bound(size_t dim)
      : c(2.0 * (3.0 * static_cast<double>(dim) + 24.0) * 0x1p-24),
        sigma(static_cast<float>((16.0 * static_cast<double>(dim) + 64.0) * 0x1p-149)) {}
  float slack(double nq) const { return static_cast<float>(2.0 * c * nq * (1.0 + 0x1p-20)) + sigma; }
};

double sq_norm(const float* x, size_t dim) {
  double s = 0.0;
  for (size_t d = 0; d < dim; ++d) s += static_cast<double>(x[d]) * static_cast<double>(x[d]);
  return s;
}

// The refs, packed for the screen: values less the common mean (groups x dim x kLanes, zero
// padded) and per ref the bound's L and U of that centred row (groups x kLanes, padding NaN so
// that it is never kept).
struct PackedRefs {
  size_t groups = 0;
  std::vector<float> values, low, high;
};

PackedRefs pack_refs(const float* refs, size_t m, size_t dim, const float* mean, const Bound& bound, int num_threads) {
  PackedRefs p;
  p.groups = (m + kGroups * kLanes - 1) / (kGroups * kLanes) * kGroups;  // whole tiles
  p.values.assign(p.groups * dim * kLanes, 0.0f);
  p.low.assign(p.groups * kLanes, std::numeric_limits<float>::quiet_NaN());
  p.high.assign(p.groups * kLanes, std::numeric_limits<float>::quiet_NaN());
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t g = 0; g < static_cast<int64_t>(p.groups); ++g)
    for (size_t l = 0; l < kLanes && g * kLanes + l < m; ++l) {
      const float* r = refs + (g * kLanes + l) * dim;
      double nr = 0.0;
      for (size_t d = 0; d < dim; ++d) {
        const float v = r[d] - mean[d];
        p.values[(g * dim + d) * kLanes + l] = v;
        nr += static_cast<double>(v) * static_cast<double>(v);
      }
      p.low[g * kLanes + l] = static_cast<float>(nr * (1.0 - bound.c));
      p.high[g * kLanes + l] = static_cast<float>(nr * (1.0 + bound.c));
    }
  return p;
}

// The screening state of one query: the running threshold and the kept refs (index, lo).
struct QueryState {
  float threshold, slack;
  size_t count;
  bool overflow;
  int64_t index[kCapacity];
  float low[kCapacity];

  void reset(float s) { threshold = std::numeric_limits<float>::infinity(), slack = s, count = 0, overflow = false; }
  // Ref `r` with screen values lo <= hi: lowers the threshold, then keeps r if lo is within it.
  void offer(int64_t r, float lo, float hi) {
    if (overflow) return;
    threshold = std::min(threshold, hi + slack);
    if (!(lo <= threshold)) return;
    if (count == kCapacity) {  // drop what the lowered threshold rules out
      size_t kept = 0;
      for (size_t i = 0; i < count; ++i)
        if (low[i] <= threshold) index[kept] = index[i], low[kept] = low[i], ++kept;
      count = kept;
      if (count == kCapacity) {  // too many near-ties (duplicated refs): the exact scan decides
        overflow = true, threshold = -std::numeric_limits<float>::infinity();
        return;
      }
    }
    index[count] = r, low[count] = lo, ++count;
  }
};

// Dot products of Rows queries with the kLanes refs of each of Groups consecutive groups from g,
// then the screen: lo = L - 2 q.r against each query's threshold (one compare per sum; the rare
// sums within it go through QueryState::offer). Rows x Groups sums stay in registers, so each
// loaded ref value and each query value serve several independent sums.
template <size_t Rows, size_t Groups>
void screen_tile(const float* const* q, size_t rows, const PackedRefs& refs, size_t dim, size_t g, QueryState* state) {
  Lanes sum[Rows][Groups] = {};
  const float* group = refs.values.data() + g * dim * kLanes;
  for (size_t d = 0; d < dim; ++d, group += kLanes) {
    Lanes r[Groups];
#pragma GCC unroll 8
    for (size_t j = 0; j < Groups; ++j) r[j] = load_lanes(group + j * dim * kLanes);
#pragma GCC unroll 16
    for (size_t t = 0; t < Rows; ++t) {
      const float value = q[t][d];
#pragma GCC unroll 8
      for (size_t j = 0; j < Groups; ++j) sum[t][j] += value * r[j];
    }
  }
  Lanes low[Groups];
  for (size_t j = 0; j < Groups; ++j) low[j] = load_lanes(refs.low.data() + (g + j) * kLanes);
  LaneInts hit = {};
#pragma GCC unroll 16
  for (size_t t = 0; t < Rows; ++t) {
    // Rows beyond `rows` repeat the last query: a -inf threshold keeps nothing of theirs.
    const float threshold = t < rows ? state[t].threshold : -std::numeric_limits<float>::infinity();
#pragma GCC unroll 8
    for (size_t j = 0; j < Groups; ++j) hit |= (low[j] - 2.0f * sum[t][j]) <= threshold;
  }
  if (!any_set(hit)) return;
  // Rare: spill the sums once (constant indices keep them in registers on the fast path).
  alignas(64) float dot[Rows][Groups][kLanes];
#pragma GCC unroll 16
  for (size_t t = 0; t < Rows; ++t)
#pragma GCC unroll 8
    for (size_t j = 0; j < Groups; ++j) std::memcpy(dot[t][j], &sum[t][j], sizeof sum[t][j]);
  for (size_t t = 0; t < rows; ++t)
    for (size_t j = 0; j < Groups; ++j)
      for (size_t l = 0; l < kLanes; ++l) {
        const size_t k = (g + j) * kLanes + l;
        const float lo = refs.low[k] - 2.0f * dot[t][j][l];
        if (lo <= state[t].threshold) state[t].offer(static_cast<int64_t>(k), lo, refs.high[k] - 2.0f * dot[t][j][l]);
      }
}

#if defined(__AVX2__) && defined(__FMA__) && !defined(__AVX512F__) && !defined(GCNET_NN_TILE_ROWS)
// AVX2 has 16 ymm registers, and GCC's split of a 16-float vector value into two of them spills
// the 6 x 2 sums of the generic tile to the stack: written with intrinsics they stay in 12
// registers (2 for the ref loads, 1 for the broadcast query value). Same arithmetic as the
// generic tile (fused dot products, then lo = L - 2 dot).
template <>
void screen_tile<6, 1>(const float* const* q, size_t rows, const PackedRefs& refs, size_t dim, size_t g,
                       QueryState* state) {
  constexpr size_t R = 6;
  __m256 sum[R][2];
#pragma GCC unroll 6
  for (size_t t = 0; t < R; ++t) sum[t][0] = sum[t][1] = _mm256_setzero_ps();
  const float* group = refs.values.data() + g * dim * kLanes;
  const float *q0 = q[0], *q1 = q[1], *q2 = q[2], *q3 = q[3], *q4 = q[4], *q5 = q[5];
  for (size_t d = 0; d < dim; ++d, group += kLanes) {
    const __m256 r0 = _mm256_loadu_ps(group), r1 = _mm256_loadu_ps(group + 8);
    __m256 v;
#define GCNET_ROW(t, p)                          \
  v = _mm256_broadcast_ss(p + d);                \
  sum[t][0] = _mm256_fmadd_ps(v, r0, sum[t][0]); \
  sum[t][1] = _mm256_fmadd_ps(v, r1, sum[t][1]);
    GCNET_ROW(0, q0) GCNET_ROW(1, q1) GCNET_ROW(2, q2) GCNET_ROW(3, q3) GCNET_ROW(4, q4) GCNET_ROW(5, q5)
#undef GCNET_ROW
  }
  const float* low = refs.low.data() + g * kLanes;
  const __m256 l0 = _mm256_loadu_ps(low), l1 = _mm256_loadu_ps(low + 8), minus2 = _mm256_set1_ps(-2.0f);
  uint32_t hits[R], any = 0;  // per row, bit l: ref g * kLanes + l within the threshold
#pragma GCC unroll 6
  for (size_t t = 0; t < R; ++t) {
    const __m256 threshold = _mm256_set1_ps(t < rows ? state[t].threshold : -std::numeric_limits<float>::infinity());
    const auto m0 = static_cast<uint32_t>(
        _mm256_movemask_ps(_mm256_cmp_ps(_mm256_fmadd_ps(sum[t][0], minus2, l0), threshold, _CMP_LE_OQ)));
    const auto m1 = static_cast<uint32_t>(
        _mm256_movemask_ps(_mm256_cmp_ps(_mm256_fmadd_ps(sum[t][1], minus2, l1), threshold, _CMP_LE_OQ)));
    hits[t] = m0 | m1 << 8;
    any |= hits[t];
  }
  if (!any) return;
  alignas(32) float dot[R][kLanes];
#pragma GCC unroll 6
  for (size_t t = 0; t < R; ++t) _mm256_store_ps(dot[t], sum[t][0]), _mm256_store_ps(dot[t] + 8, sum[t][1]);
  for (size_t t = 0; t < rows; ++t)
    for (uint32_t bits = hits[t]; bits; bits &= bits - 1) {
      const size_t l = static_cast<size_t>(__builtin_ctz(bits));
      const size_t k = g * kLanes + l;
      const float lo = refs.low[k] - 2.0f * dot[t][l];
      if (lo <= state[t].threshold) state[t].offer(static_cast<int64_t>(k), lo, refs.high[k] - 2.0f * dot[t][l]);
    }
}
#endif

// Every ref's coordinates are finite and small enough that no square or sum of the bound
// overflows: the screen holds; otherwise (the core called directly with wild values) the exact
// scan answers alone.
bool screen_applies(const float* x, size_t count, size_t dim) {
  if (dim > (size_t{1} << 16)) return false;
  const float limit = 0x1p44f;
  for (size_t i = 0; i < count * dim; ++i)
    if (!(std::fabs(x[i]) <= limit)) return false;
  return true;
}

}  // namespace

void nearest_features(const float* queries, size_t n, const float* refs, size_t m, size_t dim, int64_t* nearest,
                      float* sq_distance, int num_threads) {
  require(m > 0 || n == 0, "cannot match features against an empty set");
  require(m / kLanes < static_cast<size_t>(std::numeric_limits<int32_t>::max()), "too many reference features");
  if (n == 0) return;
  auto answer = [&](size_t i, std::pair<float, int64_t> found) {
    nearest[i] = found.second;
    if (sq_distance) sq_distance[i] = found.first;
  };
  if (dim == 0 || !screen_applies(queries, n, dim) || !screen_applies(refs, m, dim)) {
#pragma omp parallel for num_threads(num_threads) schedule(dynamic, 16)
    for (int64_t i = 0; i < static_cast<int64_t>(n); ++i) answer(i, exact_scan(queries + i * dim, refs, m, dim));
    return;
  }
  // The screen works on rows less the refs' mean: distances do not change, but the norms, which
  // set the bound's window (c (2|q|^2 + |r|^2 + |r*|^2)), shrink from |x|^2 to the spread around
  // the mean (for FPFH levels about 50x), and with them the candidates per query.
  const Bound bound(dim);
  std::vector<float> mean(dim), centred;
  PackedRefs packed;
  ParallelErrors errors;
  errors.run([&] {
    std::vector<double> total(dim, 0.0);
    for (size_t r = 0; r < m; ++r)
      for (size_t d = 0; d < dim; ++d) total[d] += refs[r * dim + d];
    for (size_t d = 0; d < dim; ++d) mean[d] = static_cast<float>(total[d] / static_cast<double>(m));
    centred.resize(n * dim);
    packed = pack_refs(refs, m, dim, mean.data(), bound, num_threads);
  });
  errors.rethrow();
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t i = 0; i < static_cast<int64_t>(n); ++i)
    for (size_t d = 0; d < dim; ++d) centred[i * dim + d] = queries[i * dim + d] - mean[d];
  const size_t chunk_groups =
      std::max(kGroups, kChunkBytes / (dim * kLanes * sizeof(float)) / kGroups * kGroups);  // whole tiles
  const int64_t blocks = static_cast<int64_t>((n + kBlock - 1) / kBlock);
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<QueryState> state;
    errors.run([&] { state.resize(kBlock); });
#pragma omp for schedule(dynamic, 1)
    for (int64_t qb = 0; qb < blocks; ++qb) {
      if (errors.failed()) continue;
      const size_t q0 = static_cast<size_t>(qb) * kBlock;
      const size_t qn = std::min(kBlock, n - q0);
      for (size_t i = 0; i < qn; ++i) state[i].reset(bound.slack(sq_norm(centred.data() + (q0 + i) * dim, dim)));
      for (size_t g0 = 0; g0 < packed.groups; g0 += chunk_groups) {
        const size_t g1 = std::min(packed.groups, g0 + chunk_groups);
        for (size_t t0 = 0; t0 < qn; t0 += kRows) {
          const size_t rows = std::min(kRows, qn - t0);
          const float* q[kRows];
          for (size_t t = 0; t < kRows; ++t) q[t] = centred.data() + (q0 + t0 + std::min(t, rows - 1)) * dim;
          for (size_t g = g0; g < g1; g += kGroups)
            screen_tile<kRows, kGroups>(q, rows, packed, dim, g, state.data() + t0);
        }
      }
      for (size_t i = 0; i < qn; ++i) {
        const float* query = queries + (q0 + i) * dim;
        const QueryState& s = state[i];
        if (s.overflow) {
          answer(q0 + i, exact_scan(query, refs, m, dim));
          continue;
        }
        float best = std::numeric_limits<float>::infinity();
        int64_t index = -1;
        for (size_t c = 0; c < s.count; ++c) {
          if (!(s.low[c] <= s.threshold)) continue;
          const float e = exact_sq_distance(query, refs + s.index[c] * dim, dim);
          if (index < 0 || e < best || (e == best && s.index[c] < index)) best = e, index = s.index[c];
        }
        answer(q0 + i, {best, index});
      }
    }
  }
  errors.rethrow();  // only the scratch allocation can fail: the scan itself allocates nothing
}

VotingResult consistent_voting(const std::vector<FeatureLevel>& levels, size_t num_source, size_t num_target,
                               const float* target_points, double distance, int num_threads) {
  require(levels.size() >= 2,
          "consistent voting needs at least 2 feature levels, got " + std::to_string(levels.size()));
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
