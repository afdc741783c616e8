#include "gcnet/core/threads.hpp"

#include <algorithm>
#include <atomic>
#include <stdexcept>
#include <string>

#include <omp.h>

namespace gcnet {
namespace {
std::atomic<int> g_default_threads{0};
}

void set_default_num_threads(int n) {
  if (n < 0 || n > kMaxThreads)
    throw std::invalid_argument("num_threads must be in [0, " + std::to_string(kMaxThreads) +
                                "] (0 = all cores), got " + std::to_string(n));
  g_default_threads.store(n);
}

int default_num_threads() {
  const int n = g_default_threads.load();
  return n > 0 ? n : omp_get_num_procs();
}

int resolve_num_threads(int requested) {
  if (requested < 0 || requested > kMaxThreads)
    throw std::invalid_argument("num_threads must be in [1, " + std::to_string(kMaxThreads) +
                                "] (0 or None = default), got " + std::to_string(requested));
  return requested > 0 ? requested : default_num_threads();
}

int threads_for_work(int threads, size_t items, size_t items_per_thread) {
  const size_t useful = items_per_thread > 0 ? items / items_per_thread : items;
  return static_cast<int>(std::max<size_t>(1, std::min(static_cast<size_t>(std::max(threads, 1)), useful)));
}

}  // namespace gcnet
