// fit_rigid (Kabsch without scale) against known transforms: exact pairs, weights that switch
// corrupted pairs off, a mirror image (which must not come back as a reflection), degenerate sets.

#include <vector>

#include "check.hpp"
#include "gcnet/registration/rigid.hpp"
#include "random_data.hpp"

using gcnet_test::Random;

namespace {

struct Case {
  std::vector<float> src, tgt;
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
};

Case transformed(Random& rng, size_t n) {
  Case c;
  c.src = rng.box(n, 2.0, 1.0, 0.5);
  c.R = rng.rotation();
  c.t = Eigen::Vector3d(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3));
  c.tgt.resize(3 * n);
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d q = c.R * gcnet_test::point(c.src, i) + c.t;
    for (int d = 0; d < 3; ++d) c.tgt[3 * i + d] = static_cast<float>(q[d]);
  }
  return c;
}

void recovers_known_transforms() {
  Random rng(1);
  for (int trial = 0; trial < 20; ++trial) {
    const Case c = transformed(rng, 3 + 10 * trial);
    Eigen::Matrix4d T;
    CHECK(gcnet::fit_rigid(gcnet::DensePairs{c.src.data(), c.tgt.data(), nullptr}, c.src.size() / 3, T));
    // The targets are rounded to float32 (~1e-7 of the coordinates): the fit is that exact.
    CHECK(gcnet_test::rotation_error_deg(T.topLeftCorner<3, 3>(), c.R) < 1e-4);
    CHECK((T.topRightCorner<3, 1>() - c.t).norm() < 1e-5);
    const double det = T.topLeftCorner<3, 3>().determinant();
    CHECK_NEAR(det, 1.0, 1e-12);
    CHECK(T.row(3).isApprox(Eigen::RowVector4d(0, 0, 0, 1)));
  }
}

void weights_switch_pairs_off() {
  Random rng(2);
  Case c = transformed(rng, 40);
  std::vector<float> weights(40, 1.0f);
  for (size_t i = 0; i < 40; i += 2) {  // every other pair moved far off, and weighted 0
    weights[i] = 0.0f;
    for (int d = 0; d < 3; ++d) c.tgt[3 * i + d] += static_cast<float>(rng.uniform(-5, 5));
  }
  Eigen::Matrix4d T;
  CHECK(gcnet::fit_rigid(gcnet::DensePairs{c.src.data(), c.tgt.data(), weights.data()}, 40, T));
  CHECK(gcnet_test::rotation_error_deg(T.topLeftCorner<3, 3>(), c.R) < 1e-4);
  CHECK((T.topRightCorner<3, 1>() - c.t).norm() < 1e-5);
  // Unweighted, the corrupted pairs pull the fit away: the weights are what made it exact.
  CHECK(gcnet::fit_rigid(gcnet::DensePairs{c.src.data(), c.tgt.data(), nullptr}, 40, T));
  CHECK((T.topRightCorner<3, 1>() - c.t).norm() > 1e-2);
}

void mirror_image_gives_a_rotation() {
  Random rng(3);
  const size_t n = 30;
  std::vector<float> src = rng.box(n, 1, 1, 1), tgt(3 * n);
  for (size_t i = 0; i < n; ++i) {  // x mirrored: the best orthogonal map is a reflection
    tgt[3 * i] = -src[3 * i];
    tgt[3 * i + 1] = src[3 * i + 1];
    tgt[3 * i + 2] = src[3 * i + 2];
  }
  Eigen::Matrix4d T;
  CHECK(gcnet::fit_rigid(gcnet::DensePairs{src.data(), tgt.data(), nullptr}, n, T));
  const double det = T.topLeftCorner<3, 3>().determinant();
  CHECK_NEAR(det, 1.0, 1e-12);
  CHECK((T.topLeftCorner<3, 3>().transpose() * T.topLeftCorner<3, 3>()).isApprox(Eigen::Matrix3d::Identity(), 1e-12));
}

void degenerate_sets_are_refused() {
  // Collinear pairs leave the rotation about their line free.
  std::vector<float> line, moved;
  for (int i = 0; i < 10; ++i) {
    const float s = 0.1f * static_cast<float>(i);
    line.insert(line.end(), {s, 2 * s, 3 * s});
    moved.insert(moved.end(), {s + 1, 2 * s, 3 * s});
  }
  Eigen::Matrix4d T;
  CHECK(!gcnet::fit_rigid(gcnet::DensePairs{line.data(), moved.data(), nullptr}, 10, T));
  CHECK(T.isIdentity());
  // Fewer than three pairs carrying weight.
  Random rng(4);
  const Case c = transformed(rng, 10);
  std::vector<float> weights(10, 0.0f);
  weights[0] = weights[5] = 1.0f;
  CHECK(!gcnet::fit_rigid(gcnet::DensePairs{c.src.data(), c.tgt.data(), weights.data()}, 10, T));
  CHECK(T.isIdentity());
}

}  // namespace

int main() {
  RUN(recovers_known_transforms);
  RUN(weights_switch_pairs_off);
  RUN(mirror_image_gives_a_rotation);
  RUN(degenerate_sets_are_refused);
  return gcnet_test::finish();
}
