// What the core does with inputs that used to end the process or allocate without bound: an
// exception thrown inside an OpenMP region reaches the caller (ParallelErrors) instead of
// calling std::terminate (which would end this test with no result, a ctest failure); caps far
// above a cloud's size cost nothing; dense results too large, coordinates float32 cannot
// square and absurd radii are refused before anything is computed.

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Eigenvalues>

#include "check.hpp"
#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"
#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/features/normals.hpp"
#include "gcnet/search/neighbors.hpp"
#include "random_data.hpp"

namespace {

// Whether f() throws an E whose message contains `text`.
template <class E, class F>
bool throws(F&& f, const std::string& text) {
  try {
    f();
  } catch (const E& e) { return std::string(e.what()).find(text) != std::string::npos; }
  return false;
}

// The first exception of a region comes out after it, whichever thread threw; the others'
// work is skipped, and a region without failures rethrows nothing.
void exception_in_parallel_region_is_rethrown() {
  gcnet::ParallelErrors errors;
  std::vector<int> done(1000, 0);
#pragma omp parallel for num_threads(4) schedule(dynamic, 1)
  for (int i = 0; i < 1000; ++i)
    errors.run([&] {
      if (i == 37) throw std::invalid_argument("row 37");
      done[i] = 1;
    });
  CHECK(throws<std::invalid_argument>([&] { errors.rethrow(); }, "row 37"));
  CHECK(done[37] == 0);

  gcnet::ParallelErrors clean;
#pragma omp parallel for num_threads(4)
  for (int i = 0; i < 100; ++i) clean.run([&] { done[i] = 2; });
  clean.rethrow();  // must not throw
  CHECK(done[99] == 2);
}

gcnet::StackedCloud small_cloud(size_t n) {
  gcnet_test::Random rng(3);
  const std::vector<float> xyz = rng.box(n, 1.0, 0.5, 0.1);
  return gcnet::make_stacked_cloud(xyz.data(), {0, static_cast<int64_t>(n)}, "points", 2);
}

// k = 2^40 neighbours of a 200-point cloud: all of them, so every normal is the whole cloud's
// (the smallest eigenvector of its covariance, computed here in double).
void huge_cap_takes_the_whole_cloud() {
  const gcnet::StackedCloud cloud = small_cloud(200);
  const std::vector<float> normals = gcnet::estimate_normals(cloud, size_t{1} << 40, 0.0, nullptr, 2);
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < 200; ++i) mean += Eigen::Map<const Eigen::Vector3f>(cloud.point(i)).cast<double>();
  mean /= 200;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (size_t i = 0; i < 200; ++i) {
    const Eigen::Vector3d d = Eigen::Map<const Eigen::Vector3f>(cloud.point(i)).cast<double>() - mean;
    cov += d * d.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(cov);
  const Eigen::Vector3d expected = solver.eigenvectors().col(0);
  for (size_t i = 0; i < 200; ++i) {
    const Eigen::Vector3d got(normals[3 * i], normals[3 * i + 1], normals[3 * i + 2]);
    CHECK_NEAR(std::fabs(got.dot(expected)), 1.0, 1e-4);
  }
}

// Dense lists of 200 x 2^62 entries (the product wraps around 64 bits) or a radius that makes
// 30k points neighbours of each other (7.2 GB) are refused with ResultTooLarge.
void oversized_lists_are_refused() {
  const gcnet::StackedCloud cloud = small_cloud(200);
  const gcnet::SearchIndex index = gcnet::build_radius_index(cloud, 0.1, 16, 2);
  CHECK(throws<gcnet::ResultTooLarge>(
      [&] { gcnet::radius_neighbors(cloud, cloud, index, 0.1, int64_t{1} << 62, false, 2); }, "max_neighbors"));
  const gcnet::StackedCloud big = small_cloud(30000);
  const gcnet::SearchIndex all = gcnet::build_radius_index(big, 10.0, 0, 2);
  CHECK(throws<gcnet::ResultTooLarge>([&] { gcnet::radius_neighbors(big, big, all, 10.0, 0, true, 2); },
                                      "pass max_neighbors"));
}

void coordinates_and_radii_beyond_float32_are_refused() {
  std::vector<double> xyz = {0, 0, 0, 1e13, 0, 0, 0, 1, 0};
  CHECK(throws<std::invalid_argument>([&] { gcnet::make_stacked_cloud(xyz.data(), {0, 3}, "supports", 2); },
                                      "supports: coordinates reach"));
  // Far from the origin but small: re-centred, it is fine.
  xyz = {1e15, 0, 0, 1e15 + 2, 0, 0, 1e15, 1, 0};
  const gcnet::StackedCloud far = gcnet::make_stacked_cloud(xyz.data(), {0, 3}, "supports", 2);
  CHECK_NEAR(far.point(1)[0] - far.point(0)[0], 2.0, 1e-6);

  const gcnet::StackedCloud cloud = small_cloud(50);
  const gcnet::SearchIndex index = gcnet::build_radius_index(cloud, 1.0, 8, 2);
  CHECK(throws<std::invalid_argument>([&] { gcnet::radius_neighbors(cloud, cloud, index, 1e100, 8, false, 2); },
                                      "radius must be at most"));
}

}  // namespace

int main() {
  RUN(exception_in_parallel_region_is_rethrown);
  RUN(huge_cap_takes_the_whole_cloud);
  RUN(oversized_lists_are_refused);
  RUN(coordinates_and_radii_beyond_float32_are_refused);
  return gcnet_test::finish();
}
