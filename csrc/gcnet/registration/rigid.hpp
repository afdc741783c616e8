#pragma once
// Closed-form rigid fit (Kabsch / Umeyama without scale), shared by RANSAC, ICP and Python.

#include <cstddef>

#include <Eigen/Core>

namespace gcnet {

// The rigid T (4x4) minimising sum_i w_i |T src_i - tgt_i|^2 over n point pairs, where pair i
// is (src[3 * src_index(i)], tgt[3 * tgt_index(i)]). Reflection-safe: det(R) = +1 always.
// Returns false (T = identity) when fewer than 3 pairs carry weight or the pairs are collinear.
template <class Pairs>
bool fit_rigid(const Pairs& pairs, size_t n, Eigen::Matrix4d& T);

// Pairs given as two arrays of n points each and optional weights.
struct DensePairs {
  const float* src;
  const float* tgt;
  const float* weights;  // may be null
  Eigen::Vector3d source(size_t i) const { return Eigen::Vector3d(src[3 * i], src[3 * i + 1], src[3 * i + 2]); }
  Eigen::Vector3d target(size_t i) const { return Eigen::Vector3d(tgt[3 * i], tgt[3 * i + 1], tgt[3 * i + 2]); }
  double weight(size_t i) const { return weights ? weights[i] : 1.0; }
};

}  // namespace gcnet

#include "gcnet/registration/rigid_impl.hpp"
