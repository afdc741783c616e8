#include "gcnet/registration/icp.hpp"

#include <cmath>
#include <optional>

#include <Eigen/Dense>
#include <Eigen/Geometry>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"
#include "gcnet/search/neighbors.hpp"

namespace gcnet {
namespace {

// Nearest target of every transformed source point, with the per-point-to-plane system.
struct Step {
  Eigen::Matrix<double, 6, 6> JtJ = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> Jtr = Eigen::Matrix<double, 6, 1>::Zero();
  size_t pairs = 0;
  double sum_sq = 0;
};

}  // namespace

IcpResult icp_point_to_plane(const StackedCloud& source, const StackedCloud& target, const float* target_normals,
                             const Eigen::Matrix4d& initial, double inlier_threshold, size_t max_iterations,
                             int num_threads) {
  require(std::isfinite(inlier_threshold) && inlier_threshold > 0, "inlier_threshold must be a positive finite number");
  IcpResult result;
  result.transformation = initial;
  const size_t n = source.size();
  if (n == 0 || target.size() == 0) return result;
  const SearchIndex index = build_knn_index(target, 1, num_threads);
  const float max_sq = static_cast<float>(inlier_threshold * inlier_threshold);
  const float* tp = target.point(0);

  Eigen::Matrix4d T = initial;
  auto evaluate = [&](const Eigen::Matrix4d& M, bool build_system, Step& step) {
    const Eigen::Matrix3f R = M.topLeftCorner<3, 3>().cast<float>();
    const Eigen::Vector3f t = M.topRightCorner<3, 1>().cast<float>();
    ParallelErrors errors;
#pragma omp parallel num_threads(num_threads)
    {
      Step local;
      std::optional<NearestWithinResultSet> storage;
      errors.run([&] { storage.emplace(1, max_sq); });
#pragma omp for schedule(static) nowait
      for (int64_t i = 0; i < static_cast<int64_t>(n); ++i)
        errors.run([&] {
          NearestWithinResultSet& nearest = *storage;
          const Eigen::Vector3f p = R * Eigen::Map<const Eigen::Vector3f>(source.point(static_cast<size_t>(i))) + t;
          nearest.reset();
          index.with_cloud(0, [&](const auto& grid_or_tree) { grid_or_tree.search(nearest, p.data()); });
          if (nearest.size() == 0) return;
          const uint32_t j = nearest.index(0);
          ++local.pairs;
          local.sum_sq += nearest.sq_distance(0);
          if (!build_system) return;
          const Eigen::Vector3d pd = p.cast<double>();
          const Eigen::Vector3d q = Eigen::Map<const Eigen::Vector3f>(tp + 3 * j).cast<double>();
          const Eigen::Vector3d nq = Eigen::Map<const Eigen::Vector3f>(target_normals + 3 * j).cast<double>();
          Eigen::Matrix<double, 6, 1> J;
          J << pd.cross(nq), nq;
          const double r = (pd - q).dot(nq);
          local.JtJ.noalias() += J * J.transpose();
          local.Jtr.noalias() += J * r;
        });
#pragma omp critical
      {
        step.JtJ += local.JtJ;
        step.Jtr += local.Jtr;
        step.pairs += local.pairs;
        step.sum_sq += local.sum_sq;
      }
    }
    errors.rethrow();
  };

  for (size_t it = 0; it < max_iterations; ++it) {
    Step step;
    evaluate(T, true, step);
    if (step.pairs < 6) break;
    const Eigen::Matrix<double, 6, 1> x = step.JtJ.ldlt().solve(-step.Jtr);
    if (!x.allFinite()) break;
    Eigen::Matrix4d update = Eigen::Matrix4d::Identity();
    const double angle = x.head<3>().norm();
    if (angle > 0) update.topLeftCorner<3, 3>() = Eigen::AngleAxisd(angle, x.head<3>() / angle).toRotationMatrix();
    update.topRightCorner<3, 1>() = x.tail<3>();
    T = update * T;
    result.iterations = it + 1;
    if (angle < 1e-6 && x.tail<3>().norm() < 1e-6 * std::max(1.0, inlier_threshold)) break;
  }
  Step final_step;
  evaluate(T, false, final_step);
  result.transformation = T;
  result.fitness = static_cast<double>(final_step.pairs) / static_cast<double>(n);
  result.inlier_rmse = final_step.pairs ? std::sqrt(final_step.sum_sq / static_cast<double>(final_step.pairs)) : 0.0;
  return result;
}

}  // namespace gcnet
