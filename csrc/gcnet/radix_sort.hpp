#pragma once
#include <cstdint>
#include <vector>

namespace gcnet {

// Stable LSD radix sort of (key, value) pairs by key, looking only at the low `key_bits` bits.
// Stability makes the output independent of the thread count: equal keys keep their input
// order, so grid subsampling sums each voxel's points in the same order on any machine.
void radix_sort_pairs(std::vector<uint64_t>& keys, std::vector<uint32_t>& values, int key_bits,
                      int num_threads);

}  // namespace gcnet
