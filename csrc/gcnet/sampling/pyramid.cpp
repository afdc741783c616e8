#include "gcnet/sampling/pyramid.hpp"

#include <algorithm>
#include <cmath>

#include "gcnet/core/errors.hpp"
#include "gcnet/sampling/grid.hpp"
#include "gcnet/search/kpconv_neighbors.hpp"

namespace gcnet {
namespace {
std::vector<int64_t> prefix_sums(const std::vector<int64_t>& lengths) {
  std::vector<int64_t> offsets{0};
  for (int64_t n : lengths) offsets.push_back(offsets.back() + n);
  return offsets;
}

double radius_of(const PyramidParams& params, size_t l) {
  return std::ldexp(params.first_voxel * params.conv_radius, static_cast<int>(l));
}

// PyramidSearch::kKPConv: every list as the releases' collate asks batch_query for it, conv and
// pooling searches against level l within r_l, upsampling onto level l + 1 within 2 r_l = r_{l+1}
// (limited by the level-l neighbour limit there; we keep the first upsample_neighbors
// columns of those lists, which are their first columns). Every search against a level is
// within that level's radius, so one set of trees per level serves them all.
void kpconv_searches(std::vector<PyramidLevel>& pyramid, const PyramidParams& params, int num_threads) {
  const size_t levels = pyramid.size();
  std::vector<KPConvTrees> trees;
  trees.reserve(levels);
  for (size_t l = 0; l < levels; ++l)
    trees.emplace_back(pyramid[l].points.data(), prefix_sums(pyramid[l].lengths), radius_of(params, l), num_threads);
  for (size_t l = 0; l < levels; ++l) {
    const double radius = radius_of(params, l);
    const int64_t limit = params.neighbor_limits[l];
    const std::vector<int64_t> offsets = prefix_sums(pyramid[l].lengths);
    pyramid[l].neighbors =
        kpconv_radius_neighbors(pyramid[l].points.data(), offsets, trees[l], radius, limit, false, num_threads);
    if (l + 1 < levels) {
      pyramid[l].subsampling =
          kpconv_radius_neighbors(pyramid[l + 1].points.data(), prefix_sums(pyramid[l + 1].lengths), trees[l], radius,
                                  limit, false, num_threads);
      const int64_t columns = limit > 0 ? std::min(limit, params.upsample_neighbors) : params.upsample_neighbors;
      pyramid[l].upsampling = kpconv_radius_neighbors(pyramid[l].points.data(), offsets, trees[l + 1], 2 * radius,
                                                      columns, false, num_threads);
    }
  }
}
}  // namespace

template <class T>
std::vector<PyramidLevel> kpconv_pyramid(const T* points, const std::vector<int64_t>& offsets,
                                         const PyramidParams& params, int num_threads) {
  require(std::isfinite(params.first_voxel) && params.first_voxel > 0, "first_voxel must be a positive finite number");
  require(std::isfinite(params.conv_radius) && params.conv_radius > 0, "conv_radius must be a positive finite number");
  require(params.num_levels >= 1 && params.num_levels <= kMaxPyramidLevels,
          "num_levels must be in [1, " + std::to_string(kMaxPyramidLevels) + "]");
  require(params.neighbor_limits.size() == params.num_levels, "neighbor_limits must have one entry per level (" +
                                                                  std::to_string(params.num_levels) + "), got " +
                                                                  std::to_string(params.neighbor_limits.size()));
  require(params.upsample_neighbors >= 1, "upsample_neighbors must be >= 1");

  const size_t levels = params.num_levels;
  std::vector<PyramidLevel> pyramid(levels);
  std::vector<StackedCloud> clouds;
  clouds.reserve(levels);
  std::vector<SearchIndex> indices;
  indices.reserve(levels);

  for (size_t l = 0; l < levels; ++l) {
    const double voxel = std::ldexp(params.first_voxel, static_cast<int>(l));
    // Level 0 on the origin grid: the releases take a voxelised fragment's points as they are,
    // which KPConv's float32 cells would not (they merge about 3 % of a 3DMatch fragment, whose
    // points lie on the 2.5 cm planes), while the origin grid keeps every voxel of such a cloud.
    const bool release_rows = params.rows == PyramidRows::kKPConv;
    GridResult grid;
    if (l == 0) {
      grid = grid_subsample(points, offsets, voxel, nullptr, 0, num_threads, GridCells::kOrigin, nullptr,
                            release_rows ? GridOrder::kFirstPoint : GridOrder::kSorted);
    } else {
      PyramidLevel& finer = pyramid[l - 1];
      finer.parents.resize(finer.points.size() / 3);
      grid = grid_subsample(finer.points.data(), prefix_sums(finer.lengths), voxel, nullptr, 0, num_threads,
                            GridCells::kKPConv, finer.parents.data(),
                            release_rows ? GridOrder::kKPConvHash : GridOrder::kSorted);
    }
    pyramid[l].points = std::move(grid.points);
    pyramid[l].lengths = std::move(grid.lengths);
    if (params.search == PyramidSearch::kKPConv) continue;
    // Every level shares level 0's centres, so searches across levels compare like with like.
    clouds.push_back(make_stacked_cloud(pyramid[l].points.data(), prefix_sums(pyramid[l].lengths), "points",
                                        num_threads, l == 0 ? nullptr : &clouds[0].centres));
    // Conv and pooling searches on level l use r_l, and upsampling onto level l uses
    // 2 r_{l-1} = r_l: one index per level serves them all.
    const int64_t limit = params.neighbor_limits[l];
    indices.push_back(
        build_radius_index(clouds[l], radius_of(params, l), limit > 0 ? static_cast<size_t>(limit) : 0, num_threads));
  }

  if (params.search == PyramidSearch::kKPConv) {
    kpconv_searches(pyramid, params, num_threads);
    return pyramid;
  }
  for (size_t l = 0; l < levels; ++l) {
    const double radius = radius_of(params, l);
    const int64_t limit = params.neighbor_limits[l];
    pyramid[l].neighbors = radius_neighbors(clouds[l], clouds[l], indices[l], radius, limit, false, num_threads);
    if (l + 1 < levels) {
      pyramid[l].subsampling =
          radius_neighbors(clouds[l + 1], clouds[l], indices[l], radius, limit, false, num_threads);
      // Upsampling wants very few neighbours: cells sized for that scan far fewer candidates
      // than the conv grid's (measured 2x faster on 3DMatch pairs, for an index build per level).
      const SearchIndex up_index =
          build_radius_index(clouds[l + 1], 2 * radius, static_cast<size_t>(params.upsample_neighbors), num_threads);
      pyramid[l].upsampling = radius_neighbors(clouds[l], clouds[l + 1], up_index, 2 * radius,
                                               params.upsample_neighbors, false, num_threads);
    }
  }
  return pyramid;
}

template std::vector<PyramidLevel> kpconv_pyramid<float>(const float*, const std::vector<int64_t>&,
                                                         const PyramidParams&, int);
template std::vector<PyramidLevel> kpconv_pyramid<double>(const double*, const std::vector<int64_t>&,
                                                          const PyramidParams&, int);

}  // namespace gcnet
