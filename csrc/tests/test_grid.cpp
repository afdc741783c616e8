// grid_subsample (origin-anchored float64 voxels) against a brute force: the occupied voxels
// counted with std::floor(p / voxel) in double, their barycentres and feature means summed
// voxel by voxel, in (z, y, x) order; batches of clouds and every thread count alike.

#include <array>
#include <cmath>
#include <cstdint>
#include <map>
#include <vector>

#include "check.hpp"
#include "gcnet/sampling/grid.hpp"
#include "random_data.hpp"

namespace {

using Voxel = std::array<int64_t, 3>;  // (z, y, x): the output's order

struct Sums {
  double xyz[3] = {0, 0, 0};
  double feature = 0;
  int64_t count = 0;
};

// Voxel -> sums over the points of [begin, end).
std::map<Voxel, Sums> brute_force(const std::vector<float>& xyz, const std::vector<double>& features, size_t begin,
                                  size_t end, double voxel) {
  std::map<Voxel, Sums> voxels;
  for (size_t i = begin; i < end; ++i) {
    Voxel key;
    for (int d = 0; d < 3; ++d)
      key[2 - d] = static_cast<int64_t>(std::floor(static_cast<double>(xyz[3 * i + d]) / voxel));
    Sums& s = voxels[key];
    for (int d = 0; d < 3; ++d) s.xyz[d] += xyz[3 * i + d];
    s.feature += features[i];
    ++s.count;
  }
  return voxels;
}

void matches_brute_force_voxels() {
  gcnet_test::Random rng(11);
  // Two clouds of a batch: one near the origin (negative coordinates too), one offset far.
  const size_t n0 = 5000, n1 = 3000;
  std::vector<float> xyz = rng.box(n0 + n1, 2.0, 1.5, 0.4);
  for (size_t i = 0; i < n0; ++i) xyz[3 * i] -= 1.0f;
  for (size_t i = n0; i < n0 + n1; ++i) xyz[3 * i + 2] += 250.0f;
  std::vector<double> features(n0 + n1);
  for (double& f : features) f = rng.uniform(-1, 1);
  const std::vector<int64_t> offsets{0, static_cast<int64_t>(n0), static_cast<int64_t>(n0 + n1)};
  for (const double voxel : {0.05, 0.13}) {
    const auto first = gcnet::grid_subsample<double>(xyz.data(), offsets, voxel, features.data(), 1, 1);
    for (int threads : {1, 2, 3}) {
      const auto r = gcnet::grid_subsample<double>(xyz.data(), offsets, voxel, features.data(), 1, threads);
      CHECK(r.points == first.points && r.features == first.features);  // bit-identical at any count
    }
    CHECK_EQ(first.lengths.size(), size_t{2});
    size_t row = 0;
    for (size_t b = 0; b < 2; ++b) {
      const auto voxels =
          brute_force(xyz, features, static_cast<size_t>(offsets[b]), static_cast<size_t>(offsets[b + 1]), voxel);
      CHECK_EQ(first.lengths[b], static_cast<int64_t>(voxels.size()));
      if (first.lengths[b] != static_cast<int64_t>(voxels.size())) return;
      double worst = 0, worst_feature = 0;
      for (const auto& [key, s] : voxels) {
        for (int d = 0; d < 3; ++d)
          worst = std::max(worst, std::fabs(first.points[3 * row + d] - s.xyz[d] / static_cast<double>(s.count)));
        worst_feature =
            std::max(worst_feature, std::fabs(first.features[row] - s.feature / static_cast<double>(s.count)));
        ++row;
      }
      // float64 sums in another order: equal to rounding (coordinates up to ~250).
      CHECK(worst < 1e-11);
      CHECK(worst_feature < 1e-12);
    }
  }
}

void voxel_rows_name_each_points_voxel() {
  gcnet_test::Random rng(12);
  const size_t n = 2000;
  const std::vector<float> xyz = rng.box(n, 1, 1, 1);
  std::vector<int64_t> rows(n, -1);
  const double voxel = 0.1;
  const auto r = gcnet::grid_subsample<double>(xyz.data(), {0, static_cast<int64_t>(n)}, voxel, nullptr, 0, 2,
                                               gcnet::GridCells::kOrigin, rows.data());
  const auto m = static_cast<int64_t>(r.points.size() / 3);
  bool inside = true;
  for (size_t i = 0; i < n; ++i) {
    if (rows[i] < 0 || rows[i] >= m) {
      inside = false;
      break;
    }
    // The barycentre of a voxel lies in that voxel, so it names the same cell as the point.
    for (int d = 0; d < 3; ++d)
      inside = inside && std::floor(xyz[3 * i + d] / voxel) == std::floor(r.points[3 * rows[i] + d] / voxel);
  }
  CHECK(inside);
}

}  // namespace

int main() {
  RUN(matches_brute_force_voxels);
  RUN(voxel_rows_name_each_points_voxel);
  return gcnet_test::finish();
}
