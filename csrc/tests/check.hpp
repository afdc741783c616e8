#pragma once
// The checks the C++ tests use, self-written (no test framework is a dependency): a failed
// CHECK prints where it is and what it compared, the test goes on, and main returns non-zero
// if any check failed, which is what ctest reads as a failure.

#include <cmath>
#include <cstdio>
#include <exception>
#include <sstream>
#include <string>

namespace gcnet_test {

inline int& failures() {
  static int count = 0;
  return count;
}

inline bool report(bool ok, const char* what, const char* file, int line, const std::string& detail = {}) {
  if (!ok) {
    ++failures();
    std::fprintf(stderr, "%s:%d: CHECK failed: %s%s%s\n", file, line, what, detail.empty() ? "" : " -- ",
                 detail.c_str());
  }
  return ok;
}

template <class A, class B>
std::string show(const A& a, const B& b) {
  std::ostringstream out;
  out.precision(17);
  out << a << " vs " << b;
  return out.str();
}

// Runs one case; an exception counts as a failure instead of ending the test.
template <class F>
void run(const char* name, F&& body) {
  const int before = failures();
  try {
    body();
  } catch (const std::exception& e) {
    ++failures();
    std::fprintf(stderr, "%s: threw %s\n", name, e.what());
  }
  std::printf("%s %s\n", failures() == before ? "ok  " : "FAIL", name);
}

inline int finish() {
  if (failures()) std::printf("%d check(s) failed\n", failures());
  return failures() ? 1 : 0;
}

}  // namespace gcnet_test

// Variadic, so a condition may hold template arguments' commas (m.topLeftCorner<3, 3>()).
#define CHECK(...) ::gcnet_test::report(static_cast<bool>(__VA_ARGS__), #__VA_ARGS__, __FILE__, __LINE__)
#define CHECK_EQ(a, b) ::gcnet_test::report((a) == (b), #a " == " #b, __FILE__, __LINE__, ::gcnet_test::show(a, b))
#define CHECK_NEAR(a, b, tol)                                                               \
  ::gcnet_test::report(std::fabs(static_cast<double>(a) - static_cast<double>(b)) <= (tol), \
                       #a " ~ " #b " within " #tol, __FILE__, __LINE__, ::gcnet_test::show(a, b))
// Runs the case function `fn` under its own name.
#define RUN(fn) ::gcnet_test::run(#fn, fn)
