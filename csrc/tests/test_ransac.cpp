// RANSAC against a known transform: noisy inliers among uniform outliers, the pose and the
// inlier mask recovered; the same result at any thread count; the GNC polish a switch that
// leaves the hypothesis search alone; too few pairs refused without a pose.

#include <cstdint>
#include <vector>

#include "check.hpp"
#include "gcnet/registration/ransac.hpp"
#include "random_data.hpp"

namespace {

struct Pairs {
  std::vector<float> src, tgt;
  std::vector<uint8_t> inlier;
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  size_t size() const { return inlier.size(); }
};

Pairs make_pairs(uint64_t seed, size_t n, double outlier_fraction) {
  gcnet_test::Random rng(seed);
  Pairs p;
  p.src = rng.box(n, 2.0, 1.5, 0.5);
  p.tgt.resize(3 * n);
  p.inlier.resize(n);
  p.R = rng.rotation();
  p.t = Eigen::Vector3d(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1));
  for (size_t i = 0; i < n; ++i) {
    p.inlier[i] = rng.uniform() >= outlier_fraction;
    Eigen::Vector3d q = p.R * gcnet_test::point(p.src, i) + p.t;
    if (p.inlier[i])
      q += Eigen::Vector3d(rng.normal(0.01), rng.normal(0.01), rng.normal(0.01));
    else
      q = Eigen::Vector3d(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-2, 2));
    for (int d = 0; d < 3; ++d) p.tgt[3 * i + d] = static_cast<float>(q[d]);
  }
  return p;
}

bool same_result(const gcnet::RansacResult& a, const gcnet::RansacResult& b) {
  return a.transformation == b.transformation && a.inliers == b.inliers && a.num_inliers == b.num_inliers &&
         a.iterations == b.iterations && a.inlier_rmse == b.inlier_rmse && a.converged == b.converged;
}

void recovers_a_known_transform() {
  for (const double outliers : {0.5, 0.8}) {
    const Pairs p = make_pairs(outliers < 0.6 ? 41 : 42, 1500, outliers);
    for (const bool polish : {true, false}) {
      gcnet::RansacParams params;
      params.inlier_threshold = 0.05;
      params.seed = 3;
      params.polish = polish;
      const gcnet::RansacResult r = gcnet::ransac(p.src.data(), p.tgt.data(), p.size(), params, 2);
      CHECK(r.converged);
      CHECK(gcnet_test::rotation_error_deg(r.transformation.topLeftCorner<3, 3>(), p.R) < 0.5);
      CHECK((r.transformation.topRightCorner<3, 1>() - p.t).norm() < 0.02);
      // Inliers: nearly all true ones (noise 0.01 per axis against 0.05), almost no outliers.
      size_t true_in = 0, found_true = 0, found_false = 0;
      for (size_t i = 0; i < p.size(); ++i) {
        true_in += p.inlier[i];
        found_true += p.inlier[i] && r.inliers[i];
        found_false += !p.inlier[i] && r.inliers[i];
      }
      CHECK(found_true > 0.97 * true_in);
      CHECK(found_false < 0.01 * (p.size() - true_in) + 3);
      CHECK_EQ(r.num_inliers, found_true + found_false);
      CHECK(r.inlier_rmse > 0 && r.inlier_rmse < 0.05);
    }
  }
}

void thread_count_and_polish_switch() {
  const Pairs p = make_pairs(43, 1200, 0.7);
  gcnet::RansacParams params;
  params.inlier_threshold = 0.05;
  params.seed = 9;
  const auto one = gcnet::ransac(p.src.data(), p.tgt.data(), p.size(), params, 1);
  const auto three = gcnet::ransac(p.src.data(), p.tgt.data(), p.size(), params, 3);
  CHECK(same_result(one, three));
  params.polish = false;
  const auto plain = gcnet::ransac(p.src.data(), p.tgt.data(), p.size(), params, 2);
  CHECK_EQ(plain.iterations, one.iterations);  // the same hypotheses drawn
  CHECK(plain.converged);
  CHECK(!(plain.transformation == one.transformation));  // the polish moved the pose
}

void too_few_pairs() {
  const Pairs p = make_pairs(44, 2, 0.0);
  const auto r = gcnet::ransac(p.src.data(), p.tgt.data(), 2, gcnet::RansacParams{}, 1);
  CHECK(!r.converged);
  CHECK(r.transformation.isIdentity());
  CHECK_EQ(r.inliers.size(), size_t{2});
}

}  // namespace

int main() {
  RUN(recovers_a_known_transform);
  RUN(thread_count_and_polish_switch);
  RUN(too_few_pairs);
  return gcnet_test::finish();
}
