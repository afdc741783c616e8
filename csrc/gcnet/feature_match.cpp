#include "gcnet/feature_match.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Core>

#include "gcnet/errors.hpp"

namespace gcnet {
namespace {
using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
constexpr size_t kQueryBlock = 256;
constexpr size_t kRefBlock = 1024;
}  // namespace

void nearest_features(const float* queries, size_t n, const float* refs, size_t m, size_t dim, int64_t* nearest,
                      float* sq_distance, int num_threads) {
  require(m > 0 || n == 0, "cannot match features against an empty set");
  const Eigen::Map<const RowMatrix> Q(queries, static_cast<Eigen::Index>(n), static_cast<Eigen::Index>(dim));
  const Eigen::Map<const RowMatrix> R(refs, static_cast<Eigen::Index>(m), static_cast<Eigen::Index>(dim));
  const Eigen::VectorXf ref_norms = R.rowwise().squaredNorm();
  const int64_t blocks = static_cast<int64_t>((n + kQueryBlock - 1) / kQueryBlock);
  // The matrix product ranks candidates fast but rounds each column its own way, so equal
  // rows can score differently. Candidates within its rounding error of the best are kept
  // and re-scored exactly (a plain sum of squares, the same for equal rows), which makes the
  // answer exact and ties go to the lower index.
  auto exact = [&](Eigen::Index i, Eigen::Index j) { return (Q.row(i) - R.row(j)).squaredNorm(); };
#pragma omp parallel num_threads(num_threads)
  {
    RowMatrix products;
    std::vector<std::vector<std::pair<float, int64_t>>> close;
#pragma omp for schedule(dynamic, 1)
    for (int64_t qb = 0; qb < blocks; ++qb) {
      const Eigen::Index q0 = qb * static_cast<Eigen::Index>(kQueryBlock);
      const Eigen::Index qn = std::min<Eigen::Index>(kQueryBlock, static_cast<Eigen::Index>(n) - q0);
      const auto Qb = Q.middleRows(q0, qn);
      const Eigen::VectorXf query_norms = Qb.rowwise().squaredNorm();
      std::vector<float> best(qn, std::numeric_limits<float>::infinity());
      close.assign(qn, {});
      for (Eigen::Index r0 = 0; r0 < static_cast<Eigen::Index>(m); r0 += kRefBlock) {
        const Eigen::Index rn = std::min<Eigen::Index>(kRefBlock, static_cast<Eigen::Index>(m) - r0);
        products.noalias() = Qb * R.middleRows(r0, rn).transpose();
        for (Eigen::Index i = 0; i < qn; ++i) {
          const float* row = products.data() + i * rn;
          const float scale = query_norms[i];
          for (Eigen::Index j = 0; j < rn; ++j) {
            // |q - r|^2 expanded; its rounding error is a few ulps of |q|^2 + |r|^2.
            const float d = query_norms[i] + ref_norms[r0 + j] - 2.0f * row[j];
            const float slack = 1e-5f * (scale + ref_norms[r0 + j]);
            if (d <= best[i] + slack) {
              best[i] = std::min(best[i], d);
              close[i].emplace_back(d - slack, r0 + j);
            }
          }
        }
      }
      for (Eigen::Index i = 0; i < qn; ++i) {
        float best_exact = std::numeric_limits<float>::infinity();
        int64_t best_index = 0;
        for (const auto& [lower_bound, j] : close[i]) {
          if (lower_bound > best[i]) continue;  // clearly beaten by the final best
          const float d = exact(q0 + i, static_cast<Eigen::Index>(j));
          if (d < best_exact || (d == best_exact && j < best_index)) {
            best_exact = d;
            best_index = j;
          }
        }
        nearest[q0 + i] = best_index;
        if (sq_distance) sq_distance[q0 + i] = best_exact;
      }
    }
  }
}

VotingResult consistent_voting(const std::vector<FeatureLevel>& levels, size_t num_source, size_t num_target,
                               const float* target_points, double distance, int num_threads) {
  require(levels.size() >= 2, "consistent voting needs at least 2 feature levels, got " +
                                  std::to_string(levels.size()));
  require(std::isfinite(distance) && distance > 0, "distance must be a positive finite number");
  const size_t L = levels.size();
  std::vector<std::vector<int64_t>> match(L, std::vector<int64_t>(num_source));
  for (size_t l = 0; l < L; ++l)
    nearest_features(levels[l].source, num_source, levels[l].target, num_target, levels[l].dim, match[l].data(),
                     nullptr, num_threads);

  const float limit_sq = static_cast<float>(distance * distance);
  auto agree = [&](int64_t a, int64_t b) {
    const float* p = target_points + 3 * a;
    const float* q = target_points + 3 * b;
    const float dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
    return dx * dx + dy * dy + dz * dz < limit_sq;
  };
  VotingResult out;
  for (size_t i = 0; i < num_source; ++i) {
    for (size_t a = 0; a + 1 < L; ++a) {
      bool fixed = false;
      for (size_t b = a + 1; b < L && !fixed; ++b) fixed = agree(match[a][i], match[b][i]);
      if (fixed) {
        out.source.push_back(static_cast<int64_t>(i));
        out.target.push_back(match[a][i]);
        out.level.push_back(static_cast<int32_t>(a));
        break;
      }
    }
  }
  return out;
}

}  // namespace gcnet
