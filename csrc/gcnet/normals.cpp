#include "gcnet/normals.hpp"

#include <cmath>
#include <limits>

#include <Eigen/Eigenvalues>

#include "gcnet/errors.hpp"

namespace gcnet {

std::vector<float> estimate_normals(const StackedCloud& cloud, size_t max_neighbors, double radius,
                                    const Eigen::Vector3d* viewpoint, int num_threads) {
  require(max_neighbors >= 1, "k must be >= 1");
  require(std::isfinite(radius) && radius >= 0, "radius must be a positive finite number or None");
  std::vector<float> normals(3 * cloud.size());
  auto normal_of = [&](size_t b, int64_t i, const uint32_t* idx, size_t m) {
    const float* base = cloud.point(static_cast<size_t>(cloud.offsets[b]));
    Eigen::Vector3d normal(0, 0, 1);
    if (m >= 3) {
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      for (size_t j = 0; j < m; ++j) mean += Eigen::Map<const Eigen::Vector3f>(base + 3 * idx[j]).cast<double>();
      mean /= static_cast<double>(m);
      Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
      for (size_t j = 0; j < m; ++j) {
        const Eigen::Vector3d d = Eigen::Map<const Eigen::Vector3f>(base + 3 * idx[j]).cast<double>() - mean;
        cov.noalias() += d * d.transpose();
      }
      if (cov.trace() > 0) {
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver;
        solver.computeDirect(cov, Eigen::ComputeEigenvectors);
        const Eigen::Vector3d v = solver.eigenvectors().col(0);  // smallest eigenvalue
        const double len = v.norm();
        if (std::isfinite(len) && len > 0) normal = v / len;
      }
    }
    if (viewpoint) {
      const Eigen::Vector3d p = Eigen::Map<const Eigen::Vector3f>(cloud.point(static_cast<size_t>(i))).cast<double>();
      if (normal.dot(*viewpoint - cloud.centres[b] - p) < 0) normal = -normal;
    }
    for (int d = 0; d < 3; ++d) normals[3 * i + d] = static_cast<float>(normal[d]);
  };
  for_each_neighborhood(cloud, max_neighbors, radius, num_threads, normal_of);
  return normals;
}

}  // namespace gcnet
