#include "gcnet/features/open3d_normals.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <string>

#include <Eigen/Eigenvalues>
#include <nanoflann.hpp>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/parallel.hpp"
#include "gcnet/search/kdtree.hpp"  // SearchParams and adopt_leaf_order

namespace gcnet {
namespace {

// One cloud's rows of the caller's N x 3 doubles, as nanoflann sees them (Open3D hands it the
// same values through an Eigen map of its 3 x N matrix, and lets it compute the bounding box).
using DoubleRows = XyzRows<double>;

// Open3D's tree: L2 metric (nanoflann::metric_L2) over doubles, leaf size 15. A fixed
// dimension only unrolls loops: the same comparisons and roundings as Open3D's dynamic one.
using Open3DTree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Adaptor<double, DoubleRows, double, uint32_t>,
                                                       DoubleRows, 3, uint32_t>;
constexpr size_t kOpen3DLeafSize = 15;

// One cloud's tree, its points in leaf order (adopt_leaf_order: the same answers, read faster).
struct Open3DCloudTree {
  DoubleRows rows;
  std::vector<double> ordered;
  std::vector<uint32_t> original;
  std::unique_ptr<Open3DTree> tree;

  void build(const double* xyz, size_t count) {
    rows = DoubleRows{xyz, count};
    if (count == 0) return;
    tree = std::make_unique<Open3DTree>(3, rows, nanoflann::KDTreeSingleIndexAdaptorParams(kOpen3DLeafSize));
    ensure_built(*tree);
    adopt_leaf_order(*tree, xyz, count, ordered, original);
    rows.xyz = ordered.data();  // the tree holds a reference to `rows`
  }
};

// Calls f(i, b, local indices, squared distances, count) for every point i of cloud b, with
// Open3D's hybrid neighbourhood of the point. Trees are built per cloud (in parallel over
// clouds), queries run in parallel; each query's answer depends on nothing but its tree.
template <class F>
void for_each_open3d_neighborhood(const double* xyz, const std::vector<int64_t>& offsets, size_t max_nn, double radius,
                                  int num_threads, F&& f) {
  require(max_nn >= 1, "k must be >= 1");
  require(std::isfinite(radius) && radius >= 0, "radius must be a positive finite number or None");
  require(!offsets.empty() && offsets.front() == 0, "lengths must describe the stacked points");
  const size_t num_clouds = offsets.size() - 1;
  // Open3D's k nearest of a cloud of fewer points are all of them: buffers no longer than that.
  int64_t longest = 0;
  for (size_t b = 0; b < num_clouds; ++b) longest = std::max(longest, offsets[b + 1] - offsets[b]);
  max_nn = std::min(max_nn, static_cast<size_t>(longest));
  if (max_nn == 0) return;
  const int64_t n = offsets.back();
  for (size_t b = 0; b < num_clouds; ++b)
    require(offsets[b + 1] - offsets[b] <= std::numeric_limits<int32_t>::max(),
            "lengths: a cloud of more than 2^31 - 1 points is not supported");
  bool finite = true;
#pragma omp parallel for schedule(static) num_threads(num_threads) reduction(&& : finite)
  for (int64_t j = 0; j < 3 * n; ++j) finite = finite && std::isfinite(xyz[j]);
  require(finite, "points contains NaN or infinite coordinates");

  std::vector<Open3DCloudTree> trees(num_clouds);  // never moved once built: each tree refers to its rows
  ParallelErrors errors;
#pragma omp parallel for schedule(dynamic, 1) num_threads(num_threads)
  for (int64_t b = 0; b < static_cast<int64_t>(num_clouds); ++b)
    errors.run([&] { trees[b].build(xyz + 3 * offsets[b], static_cast<size_t>(offsets[b + 1] - offsets[b])); });
  errors.rethrow();

  const double radius_sq = radius * radius;  // as Open3D squares it
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<uint32_t> idx;
    std::vector<double> sq;
    errors.run([&] {
      idx.resize(max_nn);
      sq.resize(max_nn);
    });
#pragma omp for schedule(dynamic, 256)
    for (int64_t i = 0; i < n; ++i)
      errors.run([&] {
        const size_t b = static_cast<size_t>(std::upper_bound(offsets.begin(), offsets.end(), i) - offsets.begin()) - 1;
        const Open3DCloudTree& t = trees[b];
        nanoflann::KNNResultSet<double, uint32_t, size_t> result(max_nn);
        result.init(idx.data(), sq.data());
        t.tree->findNeighbors(result, xyz + 3 * i, SearchParams());
        size_t count = result.size();
        if (radius > 0)
          count = static_cast<size_t>(std::lower_bound(sq.begin(), sq.begin() + count, radius_sq) - sq.begin());
        for (size_t j = 0; j < count; ++j) idx[j] = t.original[idx[j]];
        f(i, b, idx.data(), sq.data(), count);
      });
  }
  errors.rethrow();
}

// Open3D's utility::ComputeCovariance: raw moments summed in neighbourhood order, divided by
// the count, minus the outer product of the mean.
Eigen::Matrix3d open3d_covariance(const double* cloud, const uint32_t* idx, size_t count) {
  double c[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
  for (size_t j = 0; j < count; ++j) {
    const double* p = cloud + 3 * idx[j];
    c[0] += p[0];
    c[1] += p[1];
    c[2] += p[2];
    c[3] += p[0] * p[0];
    c[4] += p[0] * p[1];
    c[5] += p[0] * p[2];
    c[6] += p[1] * p[1];
    c[7] += p[1] * p[2];
    c[8] += p[2] * p[2];
  }
  const double m = static_cast<double>(count);
  for (double& v : c) v /= m;
  Eigen::Matrix3d cov;
  cov(0, 0) = c[3] - c[0] * c[0];
  cov(1, 1) = c[6] - c[1] * c[1];
  cov(2, 2) = c[8] - c[2] * c[2];
  cov(0, 1) = cov(1, 0) = c[4] - c[0] * c[1];
  cov(0, 2) = cov(2, 0) = c[5] - c[0] * c[2];
  cov(1, 2) = cov(2, 1) = c[7] - c[1] * c[2];
  return cov;
}

}  // namespace

Open3DNeighborhoods open3d_hybrid_neighborhoods(const double* xyz, const std::vector<int64_t>& offsets, size_t max_nn,
                                                double radius, int num_threads) {
  require(!offsets.empty(), "lengths must describe the stacked points");
  const int64_t n = offsets.back();
  require(n <= std::numeric_limits<int32_t>::max(), "points: more than 2^31 - 1 points is not supported");
  require(max_nn >= 1, "k must be >= 1");
  require_result_fits(static_cast<double>(n) * static_cast<double>(max_nn), 4.0, "hybrid neighbourhoods",
                      "pass a smaller k");
  Open3DNeighborhoods out;
  out.k = max_nn;
  out.indices.assign(checked_product(static_cast<size_t>(n), max_nn, "hybrid neighbourhoods"), static_cast<int32_t>(n));
  out.counts.assign(static_cast<size_t>(n), 0);
  for_each_open3d_neighborhood(xyz, offsets, max_nn, radius, num_threads,
                               [&](int64_t i, size_t b, const uint32_t* idx, const double*, size_t count) {
                                 int32_t* row = out.indices.data() + static_cast<size_t>(i) * max_nn;
                                 for (size_t j = 0; j < count; ++j) row[j] = static_cast<int32_t>(offsets[b] + idx[j]);
                                 out.counts[static_cast<size_t>(i)] = static_cast<int32_t>(count);
                               });
  return out;
}

std::vector<double> estimate_normals_open3d(const double* xyz, const std::vector<int64_t>& offsets, size_t max_nn,
                                            double radius, const Eigen::Vector3d* viewpoint, int num_threads) {
  if (viewpoint) require(viewpoint->allFinite(), "orient_towards must be a finite 3-vector");
  std::vector<double> normals(3 * static_cast<size_t>(offsets.empty() ? 0 : offsets.back()));
  for_each_open3d_neighborhood(
      xyz, offsets, max_nn, radius, num_threads,
      [&](int64_t i, size_t b, const uint32_t* idx, const double*, size_t count) {
        // EstimatePerPointCovariances: fewer than 3 neighbours give the identity.
        const Eigen::Matrix3d cov =
            count >= 3 ? open3d_covariance(xyz + 3 * offsets[b], idx, count) : Eigen::Matrix3d::Identity();
        // ComputeNormal(fast_normal_computation=false).
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver;
        solver.compute(cov, Eigen::ComputeEigenvectors);
        Eigen::Vector3d normal = solver.eigenvectors().col(0);
        if (normal.norm() == 0.0) normal = Eigen::Vector3d(0.0, 0.0, 1.0);
        // OrientNormalsTowardsCameraLocation.
        if (viewpoint) {
          const Eigen::Vector3d reference = *viewpoint - Eigen::Map<const Eigen::Vector3d>(xyz + 3 * i);
          if (normal.dot(reference) < 0.0) normal *= -1.0;
        }
        for (int d = 0; d < 3; ++d) normals[3 * static_cast<size_t>(i) + d] = normal[d];
      });
  return normals;
}

}  // namespace gcnet
