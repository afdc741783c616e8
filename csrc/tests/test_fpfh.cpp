// FPFH's own invariants: every 11-bin part of a descriptor sums to 200 (the point's SPFH, scaled
// to 100, plus its neighbours' weighted sum, scaled to 100) or to 0 (no neighbour); keypoint
// rows are the rows of the full computation, bit for bit, at any thread count; one search at the
// largest radius serves the smaller ones (the same descriptors, to rounding, as a call per
// radius); the same on a cloud too sparse for a grid (a k-d tree answers).

#include <cmath>
#include <cstdint>
#include <vector>

#include "check.hpp"
#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/features/fpfh.hpp"
#include "random_data.hpp"

namespace {

constexpr size_t kDims = 33;

struct Surface {
  gcnet::StackedCloud cloud;
  std::vector<float> normals;
};

// A wavy sheet with its analytic normals; `sparse` moves a few points far away.
Surface make_surface(uint64_t seed, size_t n, bool sparse) {
  gcnet_test::Random rng(seed);
  std::vector<float> xyz(3 * n), normals(3 * n);
  for (size_t i = 0; i < n; ++i) {
    const double x = rng.uniform(), y = rng.uniform(), z = 0.05 * std::sin(8 * x) * std::cos(6 * y);
    const double gx = 0.4 * std::cos(8 * x) * std::cos(6 * y), gy = -0.3 * std::sin(8 * x) * std::sin(6 * y);
    const double norm = std::sqrt(gx * gx + gy * gy + 1);
    const bool far = sparse && i % 101 == 0;
    xyz[3 * i] = static_cast<float>(far ? x + 4e4 : x);
    xyz[3 * i + 1] = static_cast<float>(y);
    xyz[3 * i + 2] = static_cast<float>(z);
    normals[3 * i] = static_cast<float>(-gx / norm);
    normals[3 * i + 1] = static_cast<float>(-gy / norm);
    normals[3 * i + 2] = static_cast<float>(1 / norm);
  }
  return {gcnet::make_stacked_cloud(xyz.data(), {0, static_cast<int64_t>(n)}, "points", 2), normals};
}

void parts_sum_to_200_or_0(const std::vector<float>& block) {
  size_t bad = 0, empty = 0;
  for (size_t row = 0; row < block.size() / kDims; ++row)
    for (int part = 0; part < 3; ++part) {
      double sum = 0;
      for (int b = 0; b < 11; ++b) sum += block[row * kDims + part * 11 + b];
      empty += sum == 0;
      bad += sum != 0 && std::fabs(sum - 200) > 1e-3;
    }
  CHECK_EQ(bad, size_t{0});
  CHECK(empty < block.size() / kDims);  // most points have neighbours at these radii
}

void descriptors_are_consistent(bool sparse) {
  const Surface s = make_surface(sparse ? 32 : 31, 4000, sparse);
  const std::vector<double> radii{0.06, 0.03, 0.1};
  for (const size_t cap : {size_t{0}, size_t{24}}) {
    const auto all = gcnet::fpfh(s.cloud, s.normals.data(), {}, radii, cap, 2);
    CHECK_EQ(all.size(), radii.size());
    for (const auto& block : all) parts_sum_to_200_or_0(block);
    // Keypoints (fewer than half the cloud: only their neighbourhoods are computed), any order.
    std::vector<int64_t> keys;
    for (int64_t i = 3999; i >= 0; i -= 9) keys.push_back(i);
    for (int threads : {1, 3}) {
      const auto some = gcnet::fpfh(s.cloud, s.normals.data(), keys, radii, cap, threads);
      bool same = true;
      for (size_t l = 0; l < radii.size(); ++l)
        for (size_t k = 0; k < keys.size(); ++k)
          for (size_t b = 0; b < kDims; ++b)
            same = same && some[l][k * kDims + b] == all[l][static_cast<size_t>(keys[k]) * kDims + b];
      CHECK(same);
    }
    // A call per radius: the same descriptors up to the order of the float sums.
    for (size_t l = 0; l < radii.size(); ++l) {
      const auto alone = gcnet::fpfh(s.cloud, s.normals.data(), {}, {radii[l]}, cap, 2);
      double worst = 0;
      for (size_t e = 0; e < alone[0].size(); ++e) worst = std::max(worst, double(std::fabs(alone[0][e] - all[l][e])));
      CHECK(worst < 1e-3);
    }
  }
}

}  // namespace

int main() {
  gcnet_test::run("descriptors_are_consistent (grid)", [] { descriptors_are_consistent(false); });
  gcnet_test::run("descriptors_are_consistent (tree)", [] { descriptors_are_consistent(true); });
  return gcnet_test::finish();
}
