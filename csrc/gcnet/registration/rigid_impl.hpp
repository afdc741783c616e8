#pragma once
#include <cmath>

#include <Eigen/Dense>

namespace gcnet {

template <class Pairs>
bool fit_rigid(const Pairs& pairs, size_t n, Eigen::Matrix4d& T) {
  T.setIdentity();
  double total = 0;
  Eigen::Vector3d mean_s = Eigen::Vector3d::Zero(), mean_t = Eigen::Vector3d::Zero();
  size_t weighted = 0;
  for (size_t i = 0; i < n; ++i) {
    const double w = pairs.weight(i);
    if (!(w > 0)) continue;
    ++weighted;
    total += w;
    mean_s += w * pairs.source(i);
    mean_t += w * pairs.target(i);
  }
  if (weighted < 3) return false;
  mean_s /= total;
  mean_t /= total;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  double spread = 0;
  for (size_t i = 0; i < n; ++i) {
    const double w = pairs.weight(i);
    if (!(w > 0)) continue;
    const Eigen::Vector3d ds = pairs.source(i) - mean_s;
    cov.noalias() += w * (pairs.target(i) - mean_t) * ds.transpose();
    spread += w * ds.squaredNorm();
  }
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d sv = svd.singularValues();
  // Collinear (or coincident) pairs leave the rotation about their line undetermined. Points
  // that are collinear up to float32 rounding still show a tiny second singular value (the
  // ratio is the squared relative spread, ~1e-13), so the bar sits at a spread of 1e-4.
  if (!(spread > 0) || !(sv[1] > 1e-8 * std::max(sv[0], 1e-300))) return false;
  Eigen::Matrix3d fix = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) fix(2, 2) = -1;  // no reflections
  const Eigen::Matrix3d R = svd.matrixU() * fix * svd.matrixV().transpose();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = mean_t - R * mean_s;
  return true;
}

}  // namespace gcnet
