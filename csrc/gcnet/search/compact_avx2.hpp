#pragma once
// pack_within (candidates.hpp) for AVX2 targets without AVX-512's compress, and the radius
// result set that uses it. The portable pack_within stores every candidate's key and advances
// by the test, which on AVX2 made it most of an unbounded radius search's time; here 8
// distances are tested at once and each half's keys moved to the front by one lane
// permutation from a 16-entry table. Same keys, same order as pack_within, so whatever reads
// the lists sees no difference.

#include <cstddef>
#include <cstdint>
#include <vector>

#include "gcnet/search/candidates.hpp"
#include "gcnet/search/result_sets.hpp"
#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace gcnet {

#if defined(__AVX2__)
namespace compact_detail {
// kFront[mask]: 32-bit lane indices that move the 64-bit lanes set in the 4-bit `mask` to
// the front, in order (the rest are don't-care).
struct FrontTable {
  alignas(32) uint32_t lanes[16][8];
  constexpr FrontTable() : lanes{} {
    for (int mask = 0; mask < 16; ++mask) {
      int out = 0;
      for (int lane = 0; lane < 4; ++lane)
        if (mask & (1 << lane)) {
          lanes[mask][2 * out] = static_cast<uint32_t>(2 * lane);
          lanes[mask][2 * out + 1] = static_cast<uint32_t>(2 * lane + 1);
          ++out;
        }
      for (; out < 4; ++out) lanes[mask][2 * out] = lanes[mask][2 * out + 1] = 0;
    }
  }
};
inline constexpr FrontTable kFront{};

// Keys of 4 candidates: distance bits high, index low (pack_candidate).
inline __m256i keys4(__m128i distance_bits, __m128i index) {
  return _mm256_or_si256(_mm256_slli_epi64(_mm256_cvtepu32_epi64(distance_bits), 32), _mm256_cvtepu32_epi64(index));
}
// Writes the keys of `keys` selected by the 4-bit `mask` to out, in order; returns how many.
inline size_t store_front(__m256i keys, int mask, uint64_t* out) {
  const __m256i order = _mm256_load_si256(reinterpret_cast<const __m256i*>(kFront.lanes[mask]));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(out), _mm256_permutevar8x32_epi32(keys, order));
  return static_cast<size_t>(__builtin_popcount(static_cast<unsigned>(mask)));
}
}  // namespace compact_detail
#endif

// pack_within's contract: writes pack_candidate(d2[t], index[t]) for every t < m with
// d2[t] <= bound (NaN never qualifies) to keys, in order, and returns the count; keys needs
// room for m + kCompactSlack.
inline size_t pack_within_fast(const float* d2, const uint32_t* index, size_t m, float bound, uint64_t* keys) {
#if defined(__AVX2__) && !defined(__AVX512F__)
  using namespace compact_detail;
  size_t count = 0;
  size_t t = 0;
  const __m256 limit = _mm256_set1_ps(bound);
  for (; t + 8 <= m; t += 8) {
    const __m256 d = _mm256_loadu_ps(d2 + t);
    const int keep = _mm256_movemask_ps(_mm256_cmp_ps(d, limit, _CMP_LE_OQ));
    if (!keep) continue;
    const __m256i bits = _mm256_castps_si256(d);
    const __m256i idx = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(index + t));
    // Each store writes 4 keys from `count` on, at most t + 4 <= m: within the slack.
    count += store_front(keys4(_mm256_castsi256_si128(bits), _mm256_castsi256_si128(idx)), keep & 15, keys + count);
    count += store_front(keys4(_mm256_extracti128_si256(bits, 1), _mm256_extracti128_si256(idx, 1)), keep >> 4,
                         keys + count);
  }
  return count + pack_within(d2 + t, index + t, m - t, bound, keys + count);
#else
  return pack_within(d2, index, m, bound, keys);
#endif
}

// CollectWithinResultSet (result_sets.hpp) with pack_within_fast for the grid's runs; a copy
// of it only because that file is shared search code: once pack_within itself dispatches to
// pack_within_fast, this class should go and its users take CollectWithinResultSet. Every
// point within squared radius `max_sq` (inclusive), as keys written into `out` from its start,
// in the order the index offers them; finish() trims `out` to the points found. One query per
// set.
class CollectWithinFastResultSet {
 public:
  using DistanceType = float;
  using IndexType = uint32_t;
  CollectWithinFastResultSet(std::vector<uint64_t>& out, float max_sq)
      : out_(out), max_sq_(max_sq), worst_(next_float_up(max_sq)) {}
  size_t size() const { return size_; }
  bool full() const { return true; }
  float worstDist() const { return worst_; }
  bool addPoint(float d, uint32_t index) {
    if (d <= max_sq_) {
      make_room(1);
      out_[size_++] = pack_candidate(d, index);
    }
    return true;
  }
  void add_run(const float* sq, const uint32_t* index, size_t count) {
    make_room(count);
    size_ += pack_within_fast(sq, index, count, max_sq_, out_.data() + size_);
  }
  void finish() { out_.resize(size_); }

 private:
  void make_room(size_t count) {
    const size_t needed = size_ + count + kCompactSlack;
    if (out_.size() < needed) out_.resize(std::max(2 * out_.size(), needed));
  }
  std::vector<uint64_t>& out_;
  size_t size_ = 0;
  float max_sq_;
  float worst_;
};

}  // namespace gcnet
