#include "gcnet/normals.hpp"

#include <cmath>
#include <limits>

#include <Eigen/Eigenvalues>

#include "gcnet/errors.hpp"

namespace gcnet {

std::vector<float> estimate_normals(const StackedCloud& cloud, const Forest& forest, size_t max_neighbors,
                                    double radius, const Eigen::Vector3d* viewpoint, int num_threads) {
  require(max_neighbors >= 1, "k must be >= 1");
  require(std::isfinite(radius) && radius >= 0, "radius must be a positive finite number or None");
  const float max_sq = radius > 0 ? static_cast<float>(radius * radius) : std::numeric_limits<float>::max();
  std::vector<float> normals(3 * cloud.size());

  for (size_t b = 0; b < cloud.num_clouds(); ++b) {
    const CloudTree& tree = *forest[b];
    const Eigen::Vector3d view = viewpoint ? Eigen::Vector3d(*viewpoint - cloud.centres[b]) : Eigen::Vector3d::Zero();
#pragma omp parallel num_threads(num_threads)
    {
      std::vector<uint32_t> idx(max_neighbors);
      std::vector<float> sq(max_neighbors);
#pragma omp for schedule(dynamic, 512)
      for (int64_t i = cloud.offsets[b]; i < cloud.offsets[b + 1]; ++i) {
        const float* p = cloud.point(static_cast<size_t>(i));
        NearestWithinResultSet result(idx.data(), sq.data(), max_neighbors, max_sq);
        tree.search(result, p);
        Eigen::Vector3d normal(0, 0, 1);
        const size_t m = result.size();
        if (m >= 3) {
          const float* base = cloud.point(static_cast<size_t>(tree.offset()));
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
          const Eigen::Vector3d to_view = view - Eigen::Map<const Eigen::Vector3f>(p).cast<double>();
          if (normal.dot(to_view) < 0) normal = -normal;
        }
        for (int d = 0; d < 3; ++d) normals[3 * i + d] = static_cast<float>(normal[d]);
      }
    }
  }
  return normals;
}

}  // namespace gcnet
