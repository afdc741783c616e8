#include "gcnet/features/normals.hpp"

#include <cmath>
#include <limits>

#include <Eigen/Eigenvalues>

#include "gcnet/core/errors.hpp"

namespace gcnet {

std::vector<float> estimate_normals(const StackedCloud& cloud, size_t max_neighbors, double radius,
                                    const Eigen::Vector3d* viewpoint, int num_threads) {
  require(max_neighbors >= 1, "k must be >= 1");
  require(std::isfinite(radius) && radius >= 0, "radius must be a positive finite number or None");
  if (radius > 0) require_radius(radius, "radius");
  std::vector<float> normals(3 * cloud.size());
  auto normal_of = [&](size_t b, int64_t i, const uint32_t* idx, size_t m) {
    const float* base = cloud.point(static_cast<size_t>(cloud.offsets[b]));
    Eigen::Vector3d normal(0, 0, 1);
    if (m >= 3) {
      // One pass of sums, relative to the query point (the neighbourhood is small around it,
      // so float sums lose nothing), then the covariance in double for the eigen solver.
      const float* q = cloud.point(static_cast<size_t>(i));
      float sx = 0, sy = 0, sz = 0, sxx = 0, sxy = 0, sxz = 0, syy = 0, syz = 0, szz = 0;
      for (size_t j = 0; j < m; ++j) {
        const float* p = base + 3 * idx[j];
        const float x = p[0] - q[0], y = p[1] - q[1], z = p[2] - q[2];
        sx += x, sy += y, sz += z;
        sxx += x * x, sxy += x * y, sxz += x * z, syy += y * y, syz += y * z, szz += z * z;
      }
      const double inv = 1.0 / static_cast<double>(m);
      const double mx = sx * inv, my = sy * inv, mz = sz * inv;
      Eigen::Matrix3d cov;
      cov(0, 0) = sxx * inv - mx * mx;
      cov(1, 1) = syy * inv - my * my;
      cov(2, 2) = szz * inv - mz * mz;
      cov(0, 1) = cov(1, 0) = sxy * inv - mx * my;
      cov(0, 2) = cov(2, 0) = sxz * inv - mx * mz;
      cov(1, 2) = cov(2, 1) = syz * inv - my * mz;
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
