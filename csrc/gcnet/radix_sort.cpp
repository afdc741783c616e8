#include "gcnet/radix_sort.hpp"

#include <algorithm>
#include <numeric>

#include <omp.h>

namespace gcnet {
namespace {
constexpr int kDigitBits = 11;
constexpr size_t kBuckets = size_t{1} << kDigitBits;
constexpr size_t kSmall = 2048;  // below this, a comparison sort is faster than histogramming
}  // namespace

void radix_sort_pairs(std::vector<uint64_t>& keys, std::vector<uint32_t>& values, int key_bits,
                      int num_threads) {
  const size_t n = keys.size();
  if (n < 2 || key_bits <= 0) return;
  if (n < kSmall) {
    std::vector<uint32_t> order(n);
    std::iota(order.begin(), order.end(), 0u);
    std::stable_sort(order.begin(), order.end(), [&](uint32_t a, uint32_t b) { return keys[a] < keys[b]; });
    std::vector<uint64_t> k(n);
    std::vector<uint32_t> v(n);
    for (size_t i = 0; i < n; ++i) {
      k[i] = keys[order[i]];
      v[i] = values[order[i]];
    }
    keys.swap(k);
    values.swap(v);
    return;
  }

  const int threads = std::max(1, std::min<int>(num_threads, static_cast<int>(n / kSmall) + 1));
  std::vector<uint64_t> keys_tmp(n);
  std::vector<uint32_t> values_tmp(n);
  std::vector<size_t> histogram(static_cast<size_t>(threads) * kBuckets);

  for (int shift = 0; shift < key_bits; shift += kDigitBits) {
    std::fill(histogram.begin(), histogram.end(), 0);
#pragma omp parallel num_threads(threads)
    {
      const int t = omp_get_thread_num();
      const int nt = omp_get_num_threads();
      const size_t begin = n * t / nt, end = n * (t + 1) / nt;
      size_t* h = histogram.data() + static_cast<size_t>(t) * kBuckets;
      for (size_t i = begin; i < end; ++i) ++h[(keys[i] >> shift) & (kBuckets - 1)];
#pragma omp barrier
#pragma omp single
      {
        // Exclusive prefix over (bucket, thread): thread t writes its bucket-b items after
        // those of threads < t, which is what keeps the sort stable.
        size_t running = 0;
        for (size_t b = 0; b < kBuckets; ++b)
          for (int u = 0; u < nt; ++u) {
            size_t& slot = histogram[static_cast<size_t>(u) * kBuckets + b];
            const size_t count = slot;
            slot = running;
            running += count;
          }
      }
      for (size_t i = begin; i < end; ++i) {
        const size_t pos = h[(keys[i] >> shift) & (kBuckets - 1)]++;
        keys_tmp[pos] = keys[i];
        values_tmp[pos] = values[i];
      }
    }
    keys.swap(keys_tmp);
    values.swap(values_tmp);
  }
}

}  // namespace gcnet
