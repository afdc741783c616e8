#pragma once
// Open3D's normals, reproduced: the neighbourhoods of its hybrid search and the PCA of
// PointCloud::EstimateNormals(KDTreeSearchParamHybrid(radius, max_nn),
// fast_normal_computation=false) followed by OrientNormalsTowardsCameraLocation (Open3D 0.20).
//
// The search is the one of Open3D's KDTreeFlann: a nanoflann k-d tree over the double points
// in the caller's coordinates and order (no re-centring, no float32), leaf size 15, L2 metric,
// knnSearch(max_nn), then the prefix whose squared distance is below radius^2. Which of the
// points tied at the last distance enters a neighbourhood is decided by the tree's traversal
// order, so only the same tree over the same doubles gives the same sets; Debian's nanoflann
// 1.4.x builds and walks the same tree as the 1.5.0 Open3D 0.20 bundles (checked against
// open3d's own search in tests/test_normals_open3d.py).
//
// The normal is Open3D's too: the covariance from raw moments summed in the search's order
// (E[x x^T] - E[x] E[x]^T), the identity for fewer than 3 neighbours (so such points get
// (1, 0, 0) before orientation), the eigenvector of the smallest eigenvalue from Eigen's
// iterative SelfAdjointEigenSolver, then a flip where dot(n, viewpoint - p) < 0.

#include <cstddef>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace gcnet {

// Each point's neighbourhood as Open3D's hybrid search returns it, within its own cloud of the
// stacked batch `offsets` (prefix sums of the cloud lengths): rows of `k` = max_nn indices into
// the stacked array, nearest first in nanoflann's order, padded with the point count;
// `counts` holds each row's length. radius == 0 means no radius limit (Open3D's
// KDTreeSearchParamKNN).
struct Open3DNeighborhoods {
  size_t k = 0;
  std::vector<int32_t> indices;  // N * k
  std::vector<int32_t> counts;   // N
};

// `xyz` is N x 3 row-major doubles, N = offsets.back().
Open3DNeighborhoods open3d_hybrid_neighborhoods(const double* xyz, const std::vector<int64_t>& offsets, size_t max_nn,
                                                double radius, int num_threads);

// Unit normals (3 * N doubles) exactly as Open3D computes them (see above); with a viewpoint
// (caller's frame) each is flipped to face it, otherwise the sign is the solver's.
std::vector<double> estimate_normals_open3d(const double* xyz, const std::vector<int64_t>& offsets, size_t max_nn,
                                            double radius, const Eigen::Vector3d* viewpoint, int num_threads);

}  // namespace gcnet
