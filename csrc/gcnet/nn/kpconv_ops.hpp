#pragma once
// The heavy inner loops of KPConv (Thomas et al. 2019) for the GCNet network, on raw float
// arrays: the network (PyTorch) calls them through gcnet._native where autograd is not needed.
//
// Neighbour lists are row-major (M, K) int64 indices into the supports, padded with the
// support count N. Every row is computed on its own, so results do not depend on the thread
// count.

#include <cstddef>
#include <cstdint>

namespace gcnet {

// Linear kernel-point influences: out[i, p, j] = max(0, 1 - sqrt(|s_nb(i,j) - q_i - kp_p|^2 + eps) / sigma),
// 0 for padding. queries (M, 3), supports (N, 3), kernel_points (P, 3), out (M, P, K). The
// authors' GCNet adds eps = 1e-8 to the squared distance; 0 gives the plain distance.
void kernel_influence(const float* queries, size_t m, const float* supports, size_t n, const int64_t* neighbors,
                      size_t k, const float* kernel_points, size_t p, float sigma, float eps, float* out,
                      int num_threads);

// Influence-weighted neighbour sums: out[i, p, :] = sum_j w[i, p, j] * f[nb(i, j), :].
// features (N, C), weights (M, P, K), out (M, P, C). Padding must carry zero weight.
void kernel_aggregate(const float* features, size_t n, size_t c, const int64_t* neighbors, size_t m, size_t k,
                      const float* weights, size_t p, float* out, int num_threads);

// Max over each row's neighbours: out[i, :] = max_j f[nb(i, j), :], padding skipped, 0 for a
// row without neighbours. features (N, C), out (M, C).
void neighbor_max(const float* features, size_t n, size_t c, const int64_t* neighbors, size_t m, size_t k, float* out,
                  int num_threads);

}  // namespace gcnet
