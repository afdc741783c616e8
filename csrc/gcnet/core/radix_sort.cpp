#include "gcnet/core/radix_sort.hpp"

#include <algorithm>

#include <omp.h>

namespace gcnet {
namespace {
constexpr int kMaxDigitBits = 11;  // 2048 counters per lane
constexpr size_t kSmall = 2048;    // below this, a comparison sort is faster than histogramming
// Fewer items per thread than this and waking a second thread costs more than it saves.
constexpr size_t kItemsPerThread = size_t{1} << 16;
// Each thread sorts its share as this many contiguous lanes with their own counters, stepping
// through them side by side. Neighbouring items often share a digit (points arrive in scan
// order), and one counter array would then chain every increment through the same memory
// word; four lanes give four independent chains.
constexpr int kLanesPerThread = 4;

struct KeyValue {
  uint64_t key;
  uint32_t value;
};

// Visits the items of kLanesPerThread lanes side by side: item i of every lane, then i + 1.
// Lanes differ in length by at most one item; the tails come last.
template <class Item, class Visit>
void step_through_lanes(const Item* const* src, const size_t* len, Visit visit) {
  const size_t common = *std::min_element(len, len + kLanesPerThread);
  for (size_t i = 0; i < common; ++i)
    for (int k = 0; k < kLanesPerThread; ++k) visit(k, src[k][i]);
  for (int k = 0; k < kLanesPerThread; ++k)
    for (size_t i = common; i < len[k]; ++i) visit(k, src[k][i]);
}

// Stable LSD radix sort of `items` by key_of(item) < 2^key_bits, in passes of equal digits.
// Lane l holds items [n*l/L, n*(l+1)/L) of a pass's input; the prefix sums run over (bucket,
// lane), so within a bucket lane l's items land after those of lanes < l: the sort is stable
// and its output does not depend on the number of lanes or threads. Lanes come in groups of
// kLanesPerThread, shared out among whatever threads the runtime provides.
template <class Item, class Buffer, class KeyOf>
void lsd_radix_sort(Buffer& items, int key_bits, int num_threads, KeyOf key_of) {
  const size_t n = items.size();
  if (n < 2 || key_bits <= 0) return;
  if (n < kSmall) {
    std::stable_sort(items.begin(), items.end(), [&](const Item& a, const Item& b) { return key_of(a) < key_of(b); });
    return;
  }
  const int passes = (key_bits + kMaxDigitBits - 1) / kMaxDigitBits;
  const int digit_bits = (key_bits + passes - 1) / passes;
  const size_t buckets = size_t{1} << digit_bits;
  const uint64_t mask = buckets - 1;
  const int groups = std::max(1, std::min<int>(num_threads, static_cast<int>(n / kItemsPerThread)));
  const int lanes = groups * kLanesPerThread;
  // 32-bit counters: the callers' indices are 32-bit, so n < 2^32.
  Buffer sorted(n);
  std::vector<uint32_t> counters(static_cast<size_t>(lanes) * buckets);
  std::vector<size_t> lane_begin(lanes + 1);
  for (int l = 0; l <= lanes; ++l) lane_begin[l] = n * l / lanes;
  bool skip = false;

  for (int p = 0; p < passes; ++p) {
    const int shift = p * digit_bits;
    auto digit = [&](const Item& item) { return (key_of(item) >> shift) & mask; };
    const Item* in = items.data();
    Item* out = sorted.data();
    // The lanes of group g: their counters, first items and lengths.
    auto lanes_of = [&](int g, uint32_t** h, const Item** src, size_t* len) {
      for (int k = 0; k < kLanesPerThread; ++k) {
        const int l = g * kLanesPerThread + k;
        h[k] = counters.data() + static_cast<size_t>(l) * buckets;
        src[k] = in + lane_begin[l];
        len[k] = lane_begin[l + 1] - lane_begin[l];
      }
    };
#pragma omp parallel num_threads(groups)
    {
      const int t = omp_get_thread_num(), nt = omp_get_num_threads();
      uint32_t* h[kLanesPerThread];
      const Item* src[kLanesPerThread];
      size_t len[kLanesPerThread];
      for (int g = t; g < groups; g += nt) {
        lanes_of(g, h, src, len);
        for (int k = 0; k < kLanesPerThread; ++k) std::fill(h[k], h[k] + buckets, 0u);
        step_through_lanes(src, len, [&](int k, const Item& item) { ++h[k][digit(item)]; });
      }
#pragma omp barrier
#pragma omp single
      {
        uint32_t running = 0;
        uint32_t widest = 0;
        for (size_t b = 0; b < buckets; ++b) {
          const uint32_t bucket_begin = running;
          for (int l = 0; l < lanes; ++l) {
            uint32_t& slot = counters[static_cast<size_t>(l) * buckets + b];
            const uint32_t count = slot;
            slot = running;
            running += count;
          }
          widest = std::max(widest, running - bucket_begin);
        }
        skip = widest == n;  // every key shares this digit: the order stays as it is
      }
      if (!skip)
        for (int g = t; g < groups; g += nt) {
          lanes_of(g, h, src, len);
          step_through_lanes(src, len, [&](int k, const Item& item) { out[h[k][digit(item)]++] = item; });
        }
    }
    if (!skip) items.swap(sorted);
  }
}

}  // namespace

void radix_sort_packed(PackedWords& words, int key_bits, int num_threads) {
  lsd_radix_sort<uint64_t>(words, key_bits, num_threads, [](uint64_t w) { return packed_key(w); });
}

void radix_sort_pairs(std::vector<uint64_t>& keys, std::vector<uint32_t>& values, int key_bits, int num_threads) {
  const size_t n = keys.size();
  if (key_bits <= 64 - kPackedIndexBits) {
    PackedWords words(n);
    for (size_t i = 0; i < n; ++i) words[i] = pack_key_index(keys[i], values[i]);
    radix_sort_packed(words, key_bits, num_threads);
    for (size_t i = 0; i < n; ++i) {
      keys[i] = packed_key(words[i]);
      values[i] = packed_index(words[i]);
    }
    return;
  }
  UninitVector<KeyValue> items(n);
  for (size_t i = 0; i < n; ++i) items[i] = {keys[i], values[i]};
  lsd_radix_sort<KeyValue>(items, key_bits, num_threads, [](const KeyValue& kv) { return kv.key; });
  for (size_t i = 0; i < n; ++i) {
    keys[i] = items[i].key;
    values[i] = items[i].value;
  }
}

}  // namespace gcnet
