#pragma once
// Nearest neighbours in descriptor space and consistent voting across descriptor levels.

#include <cstddef>
#include <cstdint>
#include <vector>

namespace gcnet {

// For each row of `queries` (n x dim, row-major), the index of its nearest row of `refs`
// (m x dim) in Euclidean distance, ties to the lower index, and that squared distance. Exact:
// the answer is that of a brute force over every ref of the float sum over d of (q_d - r_d)^2
// in dimension order (one fma per term where the CPU has FMA), bit for bit. A GEMM-form screen
// in register tiles finds the few refs a rounding bound cannot rule out, and only those are
// summed so (feature_match.cpp derives the bound). Memory stays O((n + m) dim).
void nearest_features(const float* queries, size_t n, const float* refs, size_t m, size_t dim, int64_t* nearest,
                      float* sq_distance, int num_threads);

// One descriptor level of the source and target samples.
struct FeatureLevel {
  const float* source;  // num_source x dim
  const float* target;  // num_target x dim
  size_t dim;
};

struct VotingResult {
  std::vector<int64_t> source, target;  // the kept correspondences
  std::vector<int32_t> level;           // the level that fixed each one (0 = first, coarsest)
};

// GCNet's consistent voting: every source sample is matched to its nearest target sample in each level;
// scanning the levels from the first, the first level whose match agrees (target points
// within `distance`) with the match of any later level fixes the correspondence; a sample
// with no agreement is dropped. For three levels this is the release's rule
// keep_h = h~m or h~l, keep_m = m~l. target_points: num_target x 3.
VotingResult consistent_voting(const std::vector<FeatureLevel>& levels, size_t num_source, size_t num_target,
                               const float* target_points, double distance, int num_threads);

}  // namespace gcnet
