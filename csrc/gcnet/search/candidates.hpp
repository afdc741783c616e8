#pragma once
// Search candidates as 64-bit keys, (squared distance, index) packed so that one integer
// compare orders them by distance, then index; and the branch-free compaction of the
// candidates within a bound that the grid scans use.

#include <cstddef>
#include <cstdint>
#include <cstring>
#if defined(__AVX512F__)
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

// Writes pack_candidate(d2[t], index[t]) for every t < m with d2[t] <= bound to keys, in
// order, and returns the count; keys needs room for m + kCompactSlack. Whether a candidate
// qualifies is a coin flip, so a branch would mispredict often: AVX-512 compresses 8 keys at
// once, other targets store every key and advance by the test.
constexpr size_t kCompactSlack = 8;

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
#endif
  for (; t < m; ++t) {
    keys[count] = pack_candidate(d2[t], index[t]);
    count += d2[t] <= bound;
  }
  return count;
}

}  // namespace gcnet
