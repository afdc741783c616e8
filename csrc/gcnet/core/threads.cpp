#include "gcnet/core/threads.hpp"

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

}  // namespace gcnet
