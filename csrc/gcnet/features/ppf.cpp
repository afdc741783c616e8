#include "gcnet/features/ppf.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

#include "gcnet/core/errors.hpp"

namespace gcnet {
namespace {

// atan2(|a x b|, a . b): accurate at every angle, unlike acos of the normalised dot product
// near 0 and pi. A zero vector (d = 0 for the point itself or a duplicate) gives 0 rather than
// atan2(0, -0) = pi.
inline float angle(const float* a, const float* b) {
  const float cx = a[1] * b[2] - a[2] * b[1];
  const float cy = a[2] * b[0] - a[0] * b[2];
  const float cz = a[0] * b[1] - a[1] * b[0];
  const float sine = std::sqrt(cx * cx + cy * cy + cz * cz);
  const float cosine = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  if (sine == 0 && cosine == 0) return 0.0f;
  return std::atan2(sine, cosine);
}

}  // namespace

PointPairFeatures point_pair_features(const StackedCloud& cloud, const float* normals, double radius, size_t k,
                                      int num_threads) {
  require(k >= 1, "k must be >= 1");
  require_radius(radius, "radius");
  PointPairFeatures out;
  // k columns (the features take 4 floats an entry besides the index), refused beyond the limit
  // before anything is allocated; the search looks for no more than a cloud holds.
  char what[96];
  std::snprintf(what, sizeof what, "point pair features with k=%zu over %zu points", k, cloud.size());
  require_result_fits(static_cast<double>(cloud.size()) * static_cast<double>(k), 4.0 * (1 + kPPFDims), what,
                      "pass a smaller k");
  // The existing radius search, capped at k: rows are exactly k wide whatever the counts.
  const SearchIndex index = build_radius_index(cloud, radius, std::min(k, longest_cloud(cloud)), num_threads);
  out.neighbors = radius_neighbors(cloud, cloud, index, radius, static_cast<int64_t>(k), false, num_threads);
  const int64_t n = static_cast<int64_t>(cloud.size());
  const int32_t pad = static_cast<int32_t>(n);
  out.features.assign(static_cast<size_t>(n) * k * kPPFDims, 0.0f);
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t i = 0; i < n; ++i) {
    const int32_t* row = out.neighbors.indices.data() + static_cast<size_t>(i) * k;
    float* f = out.features.data() + static_cast<size_t>(i) * k * kPPFDims;
    const float* pi = cloud.point(static_cast<size_t>(i));
    const float* ni = normals + 3 * i;
    for (size_t c = 0; c < k && row[c] != pad; ++c, f += kPPFDims) {
      const float* pj = cloud.point(static_cast<size_t>(row[c]));
      const float* nj = normals + 3 * static_cast<int64_t>(row[c]);
      const float d[3] = {pj[0] - pi[0], pj[1] - pi[1], pj[2] - pi[2]};
      f[0] = angle(d, ni);
      f[1] = angle(d, nj);
      f[2] = angle(ni, nj);
      f[3] = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    }
  }
  return out;
}

}  // namespace gcnet
