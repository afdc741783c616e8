#pragma once
// Reproducible test data: points, rotations and noise from one seeded generator.

#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include <Eigen/Geometry>

namespace gcnet_test {

class Random {
 public:
  explicit Random(uint64_t seed) : engine_(seed) {}
  double uniform(double lo = 0, double hi = 1) { return std::uniform_real_distribution<double>(lo, hi)(engine_); }
  double normal(double sigma = 1) { return std::normal_distribution<double>(0, sigma)(engine_); }
  // A rotation drawn uniformly (a normalised Gaussian quaternion).
  Eigen::Matrix3d rotation() {
    Eigen::Quaterniond q(normal(), normal(), normal(), normal());
    return q.normalized().toRotationMatrix();
  }
  // n points (3n floats) uniform in the box [0, size)^3.
  std::vector<float> box(size_t n, double sx, double sy, double sz) {
    std::vector<float> xyz(3 * n);
    for (size_t i = 0; i < n; ++i) {
      xyz[3 * i] = static_cast<float>(uniform(0, sx));
      xyz[3 * i + 1] = static_cast<float>(uniform(0, sy));
      xyz[3 * i + 2] = static_cast<float>(uniform(0, sz));
    }
    return xyz;
  }

 private:
  std::mt19937_64 engine_;
};

inline Eigen::Vector3d point(const std::vector<float>& xyz, size_t i) {
  return Eigen::Vector3d(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
}

// The angle (degrees) of the rotation taking R_gt to R_est.
inline double rotation_error_deg(const Eigen::Matrix3d& R_est, const Eigen::Matrix3d& R_gt) {
  const double c = std::max(-1.0, std::min(1.0, 0.5 * ((R_gt.transpose() * R_est).trace() - 1)));
  return std::acos(c) * 180.0 / 3.14159265358979323846;
}

}  // namespace gcnet_test
