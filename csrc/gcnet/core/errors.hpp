#pragma once
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <string>

namespace gcnet {

// Bad arguments become std::invalid_argument, which pybind11 turns into ValueError.
inline void require(bool ok, const std::string& message) {
  if (!ok) throw std::invalid_argument(message);
}

// A result that would take more memory than kMaxResultBytes, refused before it is allocated
// (the bindings turn it into MemoryError). The limit is generous: ordinary calls stay far
// below it, and one that reaches it is nearly always a radius or a count far too large.
class ResultTooLarge : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};
constexpr double kMaxResultBytes = 4.0 * (uint64_t{1} << 30);

// The largest coordinate (after re-centring) and radius the float32 working precision holds:
// squared distances and sums of squares over 2^31 points stay far from float32's 3.4e38.
constexpr double kMaxCoordinate = 1e12;

// a * b, or an error naming `what` when the product does not fit in size_t.
inline size_t checked_product(size_t a, size_t b, const std::string& what) {
  if (a != 0 && b > std::numeric_limits<size_t>::max() / a)
    throw ResultTooLarge(what + ": " + std::to_string(a) + " x " + std::to_string(b) + " entries overflow 64 bits");
  return a * b;
}

// Throws ResultTooLarge when `entries` of `bytes_per_entry` exceed kMaxResultBytes; `what`
// says what is counted and `advice` what to change.
inline void require_result_fits(double entries, double bytes_per_entry, const std::string& what,
                                const std::string& advice) {
  const double bytes = entries * bytes_per_entry;
  if (!(bytes > kMaxResultBytes)) return;
  char text[256];
  std::snprintf(text, sizeof text, "%s gives ~%.2g entries, %.3g GB (the limit is %.3g GB)", what.c_str(), entries,
                bytes / 1e9, kMaxResultBytes / 1e9);
  throw ResultTooLarge(std::string(text) + ": " + advice);
}

}  // namespace gcnet
