#pragma once
// Neighbour search on a uniform grid of cubic cells. Clouds that registration works on are
// voxel-subsampled, so their points are evenly spread: binning them is one radix sort (fast
// and parallel, unlike a k-d tree build), and a query scans the 3 x 3 x 3 block of cells
// around it as 9 contiguous runs of cell-sorted points. When that block cannot prove the
// answer complete (a k-nearest search whose k-th point lies farther than the block's faces),
// the search grows the block one shell of cells at a time. The cell table is dense, so a grid
// is only built when it stays small; callers fall back to a k-d tree for sparse clouds.

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <mutex>
#include <vector>

#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/search/kdtree.hpp"
#include "gcnet/search/result_sets.hpp"

namespace gcnet {

// floor() for cell coordinates: std::floor is a library call on baseline x86-64 (no SSE4.1).
inline int64_t floor_to_int(float x) {
  const float clamped = std::max(std::min(x, 4e18f), -4e18f);
  const int64_t i = static_cast<int64_t>(clamped);
  return i - (clamped < static_cast<float>(i));
}

class CellGrid {
 public:
  // Bins cloud b into cells of edge `cell_edge`. Returns null when the cloud is empty or the
  // dense cell table would exceed max(16 n, 2^21) entries (a sparse cloud: use a k-d tree).
  static std::unique_ptr<CellGrid> build(const StackedCloud& cloud, size_t b, double cell_edge, int num_threads);

  // A grid for k-nearest searches: the cell edge is chosen so that the 3 x 3 x 3 block around
  // a query usually holds its k nearest points, and is at most `max_edge` (a search radius:
  // larger cells would only add points the radius rejects).
  static std::unique_ptr<CellGrid> build_for_knn(const StackedCloud& cloud, size_t b, size_t k, int num_threads,
                                                 double max_edge = std::numeric_limits<double>::infinity());

  size_t size() const { return original_.size(); }
  int64_t offset() const { return offset_; }
  uint64_t num_cells() const { return cell_start_.size() - 1; }
  double cell_edge() const { return cell_edge_; }

  // Offers `result` (a nanoflann-style result set: worstDist() bounds what it still accepts)
  // the points around `query` as local indices, until no unscanned point can beat its bound.
  template <class ResultSet>
  void search(ResultSet& result, const float* query) const;

  // Cell key of a point, clamped into the grid: sorting queries by it makes consecutive
  // queries touch the same cells.
  uint64_t clamped_key(const float* p) const;

  // The points of the block of cells within `ring` cells (per axis, clamped to the grid) of
  // the cell holding `p` (clamped into the grid), for the queries of one cell to share: one
  // gather, then every query scans the same contiguous candidates.
  struct Block {
    int64_t lo[3], hi[3];         // the block's cells, inclusive
    std::vector<float> x, y, z;   // its points, one array per axis
    std::vector<uint32_t> index;  // their local indices
  };
  void gather_block(const float* p, int64_t ring, Block& block) const;
  // A lower bound on the distance from `query` to any point outside `block`: the distance to
  // the nearest face of the block with cells of the grid behind it (+inf: none).
  float clearance(const Block& block, const float* query) const;

  // Renames the grid's points by their cell order: point j of the sorted order is reported as
  // j from now on. Returns the local index each j had, which is cell_order() of the cloud the
  // grid was built over. The grid is then the one a build over the cloud permuted into that
  // order would make (the same box, cells and stable order within a cell), without a second
  // sort. Call it before the first search.
  std::vector<uint32_t> adopt_cell_order();

 private:
  CellGrid() = default;
  // Queries far outside the grid: the nearest points may be anywhere in the cloud, and the
  // blocks reaching them span whole planes of cells, so a k-d tree (built on first need)
  // answers them instead.
  static constexpr int64_t kFarCells = 8;
  static constexpr int64_t kMaxRowsCached = 64;
  const CloudTree& far_tree() const;
  template <class ResultSet>
  void scan_run(ResultSet& result, const float* query, int64_t row, int64_t x_lo, int64_t x_hi) const;
  // The cell holding p, clamped into the grid.
  void clamped_cell(const float* p, int64_t c[3]) const;
  // A lower bound on the distance from a query (`rel`: relative to the origin) to any point
  // outside the block of cells lo..hi: its nearest face with grid cells behind it, less a
  // slack for float rounding in which cell a point was binned (+inf: no such face).
  float face_clearance(const int64_t lo[3], const int64_t hi[3], const float rel[3]) const;

  float origin_[3];
  float cell_;
  float inv_cell_;
  double cell_edge_;
  int64_t dims_[3];
  int64_t offset_ = 0;
  std::vector<uint32_t> cell_start_;  // dims product + 1: first sorted point of each cell
  std::vector<float> xyz_;            // points sorted by cell (for the far-query tree)
  std::vector<float> xs_, ys_, zs_;   // the same, one array per axis (for vectorised scans)
  std::vector<uint32_t> original_;    // local index of each sorted point
  mutable std::once_flag far_tree_once_;
  mutable std::unique_ptr<CloudTree> far_tree_;
};

// The order in which to process the queries of cloud b: sorted by their cell in `grid`
// (stable, so independent of the thread count).
std::vector<uint32_t> cell_order(const CellGrid& grid, const StackedCloud& queries, size_t b, int num_threads);

// A spatially coherent order for the points of cloud b when no grid is at hand: sorted by the
// cell of a coarse grid holding a few points per cell.
std::vector<uint32_t> coherent_order(const StackedCloud& points, size_t b, int num_threads);

template <class ResultSet>
void CellGrid::scan_run(ResultSet& result, const float* query, int64_t row, int64_t x_lo, int64_t x_hi) const {
  const uint32_t end = cell_start_[row + x_hi + 1];
  // Distances first, in chunks the compiler vectorises (the coordinates are stored per axis),
  // then the few that beat the bound go to the result set.
  constexpr uint32_t kChunk = 64;
  alignas(32) float sq[kChunk];
  const float qx = query[0], qy = query[1], qz = query[2];
  for (uint32_t begin = cell_start_[row + x_lo]; begin < end; begin += kChunk) {
    const uint32_t count = std::min(kChunk, end - begin);
    const float* __restrict xs = xs_.data() + begin;
    const float* __restrict ys = ys_.data() + begin;
    const float* __restrict zs = zs_.data() + begin;
    for (uint32_t j = 0; j < count; ++j) {
      const float dx = xs[j] - qx, dy = ys[j] - qy, dz = zs[j] - qz;
      sq[j] = dx * dx + dy * dy + dz * dz;
    }
    if constexpr (TakesRuns<ResultSet>::value) {
      result.add_run(sq, original_.data() + begin, count);
    } else {
      for (uint32_t j = 0; j < count; ++j)
        if (sq[j] < result.worstDist()) result.addPoint(sq[j], original_[begin + j]);
    }
  }
}

template <class ResultSet>
void CellGrid::search(ResultSet& result, const float* query) const {
  int64_t c[3];
  int64_t ring = 0;  // a query outside the grid starts with the first block reaching it
  float rel[3];      // the query relative to the grid origin
  for (int d = 0; d < 3; ++d) {
    rel[d] = query[d] - origin_[d];
    c[d] = floor_to_int(rel[d] * inv_cell_);
    const int64_t outside = c[d] < 0 ? -c[d] - 1 : (c[d] >= dims_[d] ? c[d] - dims_[d] : 0);
    ring = std::max(ring, outside);
  }
  if (ring > kFarCells) {
    IndexMapped<ResultSet> translated{result, original_.data()};
    far_tree().search(translated, query);
    return;
  }
  // A lower bound on the distance along axis d from the query to any point of cell i; the
  // slack absorbs float rounding in which cell a point was binned.
  const float slack = 1e-5f * cell_;
  auto gap = [&](int d, int64_t i) {
    const float below = static_cast<float>(i) * cell_ - rel[d], above = rel[d] - static_cast<float>(i + 1) * cell_;
    return std::max(0.0f, std::max(below, above) - slack);
  };
  int64_t prev_lo[3] = {0, 0, 0}, prev_hi[3] = {-1, -1, -1};  // the block already scanned (none yet)
  for (;;) {
    // The block of cells within `ring + 1` of the query's cell, clamped to the grid.
    int64_t lo[3], hi[3];
    bool whole_grid = true;
    for (int d = 0; d < 3; ++d) {
      lo[d] = std::max<int64_t>(c[d] - ring - 1, 0);
      hi[d] = std::min<int64_t>(c[d] + ring + 1, dims_[d] - 1);
      whole_grid = whole_grid && lo[d] == 0 && hi[d] == dims_[d] - 1;
    }
    if (lo[0] <= hi[0] && lo[1] <= hi[1] && lo[2] <= hi[2]) {
      // Squared gaps of the block's rows along y, computed once for every z.
      float gy_sq[kMaxRowsCached];
      const bool cached = hi[1] - lo[1] < kMaxRowsCached;
      if (cached)
        for (int64_t y = lo[1]; y <= hi[1]; ++y) {
          const float g = gap(1, y);
          gy_sq[y - lo[1]] = g * g;
        }
      for (int64_t z = lo[2]; z <= hi[2]; ++z) {
        const float gz = gap(2, z);
        const float room_z = result.worstDist() - gz * gz;
        if (room_z < 0) continue;
        const bool z_seen = z >= prev_lo[2] && z <= prev_hi[2];
        for (int64_t y = lo[1]; y <= hi[1]; ++y) {
          // Skip rows entirely beyond the current bound, and trim the rest to the cells the
          // bound can still reach along x.
          float gy2;
          if (cached) {
            gy2 = gy_sq[y - lo[1]];
          } else {
            const float g = gap(1, y);
            gy2 = g * g;
          }
          const float room = result.worstDist() - gz * gz - gy2;
          if (room < 0) continue;
          const float reach = std::sqrt(room) + slack;  // may be +inf: floor_to_int clamps
          const int64_t x_lo = std::max(lo[0], floor_to_int((rel[0] - reach) * inv_cell_));
          const int64_t x_hi = std::min(hi[0], floor_to_int((rel[0] + reach) * inv_cell_));
          if (x_lo > x_hi) continue;
          const int64_t row = dims_[0] * (y + dims_[1] * z);
          if (z_seen && y >= prev_lo[1] && y <= prev_hi[1]) {  // only the cells new to this block
            if (x_lo < prev_lo[0]) scan_run(result, query, row, x_lo, std::min(x_hi, prev_lo[0] - 1));
            if (x_hi > prev_hi[0]) scan_run(result, query, row, std::max(x_lo, prev_hi[0] + 1), x_hi);
          } else {
            scan_run(result, query, row, x_lo, x_hi);
          }
        }
      }
      for (int d = 0; d < 3; ++d) {
        prev_lo[d] = lo[d];
        prev_hi[d] = hi[d];
      }
    }
    if (whole_grid) return;
    // Every unscanned point lies beyond the nearest face of the block that has cells behind it.
    const float covered = face_clearance(lo, hi, rel);
    const float bound = result.worstDist();
    if (covered > 0 && covered * covered >= bound) return;
    // Grow straight to a block that covers the current bound (one shell at a time would crawl
    // when the nearest points are far, e.g. a query far outside the cloud); with no bound yet,
    // double the block.
    const float needed = std::sqrt(bound) * inv_cell_;
    ring = needed < 4e18f ? std::max(ring + 1, static_cast<int64_t>(needed) + 1) : 2 * ring + 1;
  }
}

}  // namespace gcnet
