#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

#include "gcnet/search/neighbors.hpp"

namespace gcnet {

// One resolution of the KPConv input pyramid (as the GCNet release builds it).
struct PyramidLevel {
  std::vector<double> points;    // 3 * N_l, caller's frame
  std::vector<int64_t> lengths;  // points per cloud
  NeighborLists neighbors;       // level l -> level l within conv radius r_l
  NeighborLists subsampling;     // level l+1 -> level l within r_l (empty at the last level)
  NeighborLists upsampling;      // level l -> level l+1 within 2 r_l, nearest first (empty at the last level)
  std::vector<int64_t> parents;  // N_l rows of level l+1: the voxel each level-l point was averaged into
                                 // (empty at the last level)
};

// The order of the pyramid's rows.
enum class PyramidRows {
  kSorted,  // every level sorted by voxel (GridOrder::kSorted)
  // The releases' rows: level 0 in the input's order (GridOrder::kFirstPoint, which keeps a
  // voxelised cloud as it is), the coarser levels in the order KPConv's grid subsampling hands
  // its voxels back (GridOrder::kKPConvHash).
  kKPConv,
};

// How the neighbour lists are searched.
enum class PyramidSearch {
  // Nearest first with ties by index, within the radius inclusive, on re-centred coordinates
  // (neighbors.hpp's grids and trees).
  kFast,
  // The releases' lists: KPConv's batch_query (kpconv_neighbors.hpp), ties in its order, within
  // the radius strictly, on the caller's coordinates in float32.
  kKPConv,
};

// The most levels a pyramid may have: the coarsest voxel is then 2^31 first voxels, beyond any
// cloud whose coordinates float32 holds.
constexpr size_t kMaxPyramidLevels = 32;

struct PyramidParams {
  double first_voxel = 0.025;  // grid of level 0; level l uses first_voxel * 2^l
  size_t num_levels = 4;
  double conv_radius = 2.5;              // r_l = first_voxel * conv_radius * 2^l
  std::vector<int64_t> neighbor_limits;  // one per level, <= 0 for unbounded
  int64_t upsample_neighbors = 1;
  PyramidRows rows = PyramidRows::kSorted;
  PyramidSearch search = PyramidSearch::kFast;
};

// The whole pyramid in one call: level 0 is the input subsampled at first_voxel on the origin
// grid (which leaves a cloud already voxelised at first_voxel as it is), each further level
// subsamples the previous one at twice its voxel in KPConv's cells (GridCells::kKPConv, the
// cells of the releases' pyramids), rows ordered as params.rows says, and one index per level
// and cloud serves every search against that level. With PyramidRows::kKPConv and
// PyramidSearch::kKPConv a voxelised cloud gets the very batch the releases' collate builds for
// it: the same rows in the same order, the same neighbour, pooling and upsampling lists.
template <class T>
std::vector<PyramidLevel> kpconv_pyramid(const T* points, const std::vector<int64_t>& offsets,
                                         const PyramidParams& params, int num_threads);

}  // namespace gcnet
