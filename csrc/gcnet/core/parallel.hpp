#pragma once
// An exception that leaves an OpenMP parallel region calls std::terminate, which kills the
// Python interpreter. Every region that can throw (it allocates, or calls code that checks its
// input) runs its work through a ParallelErrors: the first exception is kept, the remaining
// work is skipped, and rethrow() raises it after the region, on the calling thread.
//
//   ParallelErrors errors;
//   #pragma omp parallel
//   {
//     std::vector<float> scratch;
//     errors.run([&] { scratch.resize(k); });
//   #pragma omp for
//     for (...) errors.run([&] { ... });
//   }
//   errors.rethrow();
//
// Every thread still reaches every worksharing construct and barrier (run() never throws), so
// a failure cannot deadlock the region either.

#include <atomic>
#include <exception>

namespace gcnet {

class ParallelErrors {
 public:
  // Runs f() unless an earlier call failed; keeps the first exception. Never throws.
  template <class F>
  void run(F&& f) noexcept {
    if (failed()) return;
    try {
      f();
    } catch (...) {
      if (!claimed_.exchange(true)) first_ = std::current_exception();
      failed_.store(true, std::memory_order_release);
    }
  }
  bool failed() const noexcept { return failed_.load(std::memory_order_relaxed); }
  // After the region: raises the first exception, if any.
  void rethrow() const {
    if (failed_.load(std::memory_order_acquire)) std::rethrow_exception(first_);
  }

 private:
  std::atomic<bool> claimed_{false};
  std::atomic<bool> failed_{false};
  std::exception_ptr first_;
};

}  // namespace gcnet
