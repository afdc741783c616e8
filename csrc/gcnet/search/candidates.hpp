#pragma once
// Search candidates as 64-bit keys, (squared distance, index) packed so that one integer
// compare orders them by distance, then index; and the branch-free compaction of the
// candidates within a bound that the grid scans use.

#include <cstddef>
#include <cstdint>
#include <cstring>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace gcnet {

// A candidate as one 64-bit key: the bits of a non-negative float sort like the float, so
// (squared distance, index) pairs order by distance, then index, with one integer compare.
inline uint64_t pack_candidate(float sq_distance, uint32_t index) {
  uint32_t bits;
  std::memcpy(&bits, &sq_distance, sizeof bits);
  return (static_cast<uint64_t>(bits) << 32) | index;
}
inline uint32_t candidate_index(uint64_t key) { return static_cast<uint32_t>(key); }
inline float candidate_distance(uint64_t key) {
  const uint32_t bits = static_cast<uint32_t>(key >> 32);
  float d;
  std::memcpy(&d, &bits, sizeof d);
  return d;
}

// Writes pack_candidate(d2[t], index[t]) for every t < m with d2[t] <= bound (NaN never
// qualifies) to keys, in order, and returns the count; keys needs room for m + kCompactSlack.
// Whether a candidate qualifies is a coin flip, so a branch would mispredict often: AVX-512
// compresses 8 keys at once; AVX2 tests 8 distances at once and moves each half's keys to the
// front with one lane permutation from a 16-entry table; other targets store every key and
// advance by the test (on AVX2 that was most of an unbounded radius search's time).
constexpr size_t kCompactSlack = 8;

#if defined(__AVX2__) && !defined(__AVX512F__)
namespace compact_detail {
// kFront.lanes[mask]: 32-bit lane indices that move the 64-bit lanes set in the 4-bit `mask`
// to the front, in order (the rest are don't-care).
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

inline size_t pack_within(const float* d2, const uint32_t* index, size_t m, float bound, uint64_t* keys) {
  size_t count = 0;
  size_t t = 0;
#if defined(__AVX512F__)
  const __m256 limit = _mm256_set1_ps(bound);
  for (; t + 8 <= m; t += 8) {
    const __m256 d = _mm256_loadu_ps(d2 + t);
    const __mmask8 keep = _mm256_cmp_ps_mask(d, limit, _CMP_LE_OQ);
    if (!keep) continue;
    // The zero-masked forms: GCC 12 warns (wrongly) on the unmasked ones' undefined source.
    const __m512i hi = _mm512_maskz_slli_epi64(0xFF, _mm512_maskz_cvtepu32_epi64(0xFF, _mm256_castps_si256(d)), 32);
    const __m512i lo =
        _mm512_maskz_cvtepu32_epi64(0xFF, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(index + t)));
    _mm512_storeu_si512(keys + count, _mm512_maskz_compress_epi64(keep, _mm512_or_si512(hi, lo)));
    count += static_cast<size_t>(__builtin_popcount(keep));
  }
#elif defined(__AVX2__)
  const __m256 limit = _mm256_set1_ps(bound);
  for (; t + 8 <= m; t += 8) {
    const __m256 d = _mm256_loadu_ps(d2 + t);
    const int keep = _mm256_movemask_ps(_mm256_cmp_ps(d, limit, _CMP_LE_OQ));
    if (!keep) continue;
    const __m256i bits = _mm256_castps_si256(d);
    const __m256i idx = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(index + t));
    // Each store writes 4 keys from `count` on, at most t + 4 <= m: within the slack.
    count += compact_detail::store_front(
        compact_detail::keys4(_mm256_castsi256_si128(bits), _mm256_castsi256_si128(idx)), keep & 15, keys + count);
    count += compact_detail::store_front(
        compact_detail::keys4(_mm256_extracti128_si256(bits, 1), _mm256_extracti128_si256(idx, 1)), keep >> 4,
        keys + count);
  }
#endif
  for (; t < m; ++t) {
    keys[count] = pack_candidate(d2[t], index[t]);
    count += d2[t] <= bound;
  }
  return count;
}

}  // namespace gcnet
