#pragma once
#include <cstdint>
#include <vector>

#include "gcnet/core/uninitialized.hpp"

namespace gcnet {

// A sort key and a 32-bit index in one word, the key above the index. Sorting such words moves
// 8 bytes per item instead of 12 (two arrays), and equal keys stay in index order.
constexpr int kPackedIndexBits = 32;
inline uint64_t pack_key_index(uint64_t key, uint32_t index) { return key << kPackedIndexBits | index; }
inline uint64_t packed_key(uint64_t word) { return word >> kPackedIndexBits; }
inline uint32_t packed_index(uint64_t word) { return static_cast<uint32_t>(word); }
using PackedWords = UninitVector<uint64_t>;

// Stable LSD radix sort of packed words by their key, whose values lie below 2^key_bits
// (key_bits <= 32). Output is identical for any thread count.
void radix_sort_packed(PackedWords& words, int key_bits, int num_threads);

// Stable LSD radix sort of (key, value) pairs by key, keys below 2^key_bits. Stability makes
// the output independent of the thread count: equal keys keep their input order, so grid
// subsampling sums each voxel's points in the same order on any machine.
void radix_sort_pairs(std::vector<uint64_t>& keys, std::vector<uint32_t>& values, int key_bits, int num_threads);

}  // namespace gcnet
