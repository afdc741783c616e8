#include "gcnet/search/cell_grid.hpp"

#include <algorithm>
#include <limits>

#include "gcnet/core/radix_sort.hpp"

namespace gcnet {
namespace {
// A margin on the cell edge, so that float rounding of a cell coordinate can never make a
// block's faces look farther than they are.
constexpr double kCellMargin = 1.0 + 1e-4;

int bits_for(uint64_t count) {
  int bits = 0;
  while (bits < 64 && (uint64_t{1} << bits) < count) ++bits;
  return bits;
}

struct Box {
  float lo[3], hi[3];
};

Box bounding_box(const float* pts, size_t n, int num_threads) {
  float lo[3], hi[3];
  for (int d = 0; d < 3; ++d) {
    lo[d] = std::numeric_limits<float>::infinity();
    hi[d] = -std::numeric_limits<float>::infinity();
  }
#pragma omp parallel for num_threads(num_threads) reduction(min : lo[ : 3]) reduction(max : hi[ : 3]) schedule(static)
  for (size_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) {
      lo[d] = std::min(lo[d], pts[3 * i + d]);
      hi[d] = std::max(hi[d], pts[3 * i + d]);
    }
  Box box;
  for (int d = 0; d < 3; ++d) {
    box.lo[d] = lo[d];
    box.hi[d] = hi[d];
  }
  return box;
}

// The edge of a cube holding `per_cell` points on average if the cloud filled its box.
double edge_for_occupancy(const Box& box, size_t n, double per_cell) {
  double extent[3], longest = 0;
  for (int d = 0; d < 3; ++d) longest = std::max(longest, extent[d] = static_cast<double>(box.hi[d]) - box.lo[d]);
  if (!(longest > 0)) return 1.0;  // all points coincide: any cell works
  double volume = 1;
  for (int d = 0; d < 3; ++d) volume *= std::max(extent[d], longest * 1e-3);
  return std::cbrt(volume * per_cell / static_cast<double>(n));
}

}  // namespace

std::unique_ptr<CellGrid> CellGrid::build(const StackedCloud& cloud, size_t b, double cell_edge, int num_threads) {
  const int64_t begin = cloud.offsets[b];
  const size_t n = static_cast<size_t>(cloud.length(b));
  if (n == 0 || n >= std::numeric_limits<uint32_t>::max() || !(cell_edge > 0)) return nullptr;
  const float* pts = cloud.point(static_cast<size_t>(begin));
  const Box box = bounding_box(pts, n, num_threads);

  const double max_cells = std::max<double>(16.0 * static_cast<double>(n), double(1 << 21));
  std::unique_ptr<CellGrid> grid(new CellGrid());
  grid->cell_edge_ = cell_edge;
  grid->cell_ = static_cast<float>(cell_edge * kCellMargin);
  grid->inv_cell_ = static_cast<float>(1.0 / (cell_edge * kCellMargin));
  grid->offset_ = begin;
  double cells = 1;
  for (int d = 0; d < 3; ++d) {
    grid->origin_[d] = box.lo[d];
    // The same float expression as clamped_key(), which is monotonic in the coordinate, so the
    // farthest point lands in the last cell and no support is ever clamped.
    const float top = (box.hi[d] - box.lo[d]) * grid->inv_cell_;
    if (!(top < 1e9f)) return nullptr;
    grid->dims_[d] = floor_to_int(top) + 1;
    cells *= static_cast<double>(grid->dims_[d]);
  }
  if (!(cells <= max_cells)) return nullptr;

  std::vector<uint64_t> keys(n);
  std::vector<uint32_t> order(n);
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (size_t i = 0; i < n; ++i) {
    keys[i] = grid->clamped_key(pts + 3 * i);
    order[i] = static_cast<uint32_t>(i);
  }
  const uint64_t total = static_cast<uint64_t>(cells);
  radix_sort_pairs(keys, order, bits_for(total), num_threads);

  grid->cell_start_.assign(total + 1, 0);
  for (size_t j = 0; j < n; ++j) ++grid->cell_start_[keys[j] + 1];
  for (uint64_t k = 0; k < total; ++k) grid->cell_start_[k + 1] += grid->cell_start_[k];
  grid->xyz_.resize(3 * n);
  grid->xs_.resize(n);
  grid->ys_.resize(n);
  grid->zs_.resize(n);
  grid->original_ = std::move(order);
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (size_t j = 0; j < n; ++j) {
    const float* p = pts + 3 * grid->original_[j];
    for (int d = 0; d < 3; ++d) grid->xyz_[3 * j + d] = p[d];
    grid->xs_[j] = p[0];
    grid->ys_[j] = p[1];
    grid->zs_[j] = p[2];
  }
  return grid;
}

std::unique_ptr<CellGrid> CellGrid::build_for_knn(const StackedCloud& cloud, size_t b, size_t k, int num_threads,
                                                  double max_edge) {
  const size_t n = static_cast<size_t>(cloud.length(b));
  if (n == 0) return nullptr;
  // Cells of ~k/4 points: the k-th neighbour lies one to two cells away, and the shells a
  // search adds are cheap to scan (measured on 3DMatch fragments: k/2 or k/9 cost 5-20 %
  // more instructions for normals and kNN). At least 4 points: the queries of a cell share
  // one gathered block, and for k = 1 (upsampling, ICP) cells of one point gathered it for
  // too few queries (k = 1 between aligned 3DMatch fragments: 1.3x faster with 4).
  const double wanted = std::max(4.0, static_cast<double>(k) / 4.0);
  const Box box = bounding_box(cloud.point(static_cast<size_t>(cloud.offsets[b])), n, num_threads);
  const double edge = std::min(edge_for_occupancy(box, n, wanted), max_edge);
  std::unique_ptr<CellGrid> grid = build(cloud, b, edge, num_threads);
  if (!grid) return nullptr;
  // Scans and surfaces fill a small part of their box: measure the occupancy of the occupied
  // cells and rescale once, assuming points spread over surfaces (occupancy ~ edge^2).
  uint64_t occupied = 0;
  for (uint64_t c = 0; c < grid->num_cells(); ++c) occupied += grid->cell_start_[c + 1] > grid->cell_start_[c];
  const double occupancy = static_cast<double>(n) / static_cast<double>(std::max<uint64_t>(occupied, 1));
  const double ratio = wanted / occupancy;
  const double better = std::min(edge * std::sqrt(ratio), max_edge);
  if (better < 0.7 * edge || better > 1.4 * edge) {
    std::unique_ptr<CellGrid> rescaled = build(cloud, b, better, num_threads);
    if (rescaled) grid = std::move(rescaled);
  }
  return grid;
}

const CloudTree& CellGrid::far_tree() const {
  std::call_once(far_tree_once_, [this] { far_tree_ = std::make_unique<CloudTree>(xyz_.data(), size(), offset_); });
  return *far_tree_;
}

void CellGrid::clamped_cell(const float* p, int64_t c[3]) const {
  for (int d = 0; d < 3; ++d)
    c[d] = std::min(std::max<int64_t>(floor_to_int((p[d] - origin_[d]) * inv_cell_), 0), dims_[d] - 1);
}

uint64_t CellGrid::clamped_key(const float* p) const {
  int64_t c[3];
  clamped_cell(p, c);
  return static_cast<uint64_t>(c[0] + dims_[0] * (c[1] + dims_[1] * c[2]));
}

float CellGrid::face_clearance(const int64_t lo[3], const int64_t hi[3], const float rel[3]) const {
  float clear = std::numeric_limits<float>::infinity();
  for (int d = 0; d < 3; ++d) {
    if (lo[d] > 0) clear = std::min(clear, rel[d] - static_cast<float>(lo[d]) * cell_);
    if (hi[d] < dims_[d] - 1) clear = std::min(clear, static_cast<float>(hi[d] + 1) * cell_ - rel[d]);
  }
  return clear - 1e-5f * cell_;
}

void CellGrid::gather_block(const float* p, int64_t ring, Block& block) const {
  int64_t c[3];
  clamped_cell(p, c);
  for (int d = 0; d < 3; ++d) {
    block.lo[d] = std::max<int64_t>(c[d] - ring, 0);
    block.hi[d] = std::min<int64_t>(c[d] + ring, dims_[d] - 1);
  }
  block.x.clear(), block.y.clear(), block.z.clear(), block.index.clear();
  for (int64_t z = block.lo[2]; z <= block.hi[2]; ++z)
    for (int64_t y = block.lo[1]; y <= block.hi[1]; ++y) {
      const int64_t row = dims_[0] * (y + dims_[1] * z);
      const uint32_t begin = cell_start_[row + block.lo[0]], end = cell_start_[row + block.hi[0] + 1];
      block.x.insert(block.x.end(), xs_.begin() + begin, xs_.begin() + end);
      block.y.insert(block.y.end(), ys_.begin() + begin, ys_.begin() + end);
      block.z.insert(block.z.end(), zs_.begin() + begin, zs_.begin() + end);
      block.index.insert(block.index.end(), original_.begin() + begin, original_.begin() + end);
    }
}

float CellGrid::clearance(const Block& block, const float* query) const {
  const float rel[3] = {query[0] - origin_[0], query[1] - origin_[1], query[2] - origin_[2]};
  return face_clearance(block.lo, block.hi, rel);
}

std::vector<uint32_t> CellGrid::adopt_cell_order() {
  std::vector<uint32_t> order(original_.size());
  for (size_t j = 0; j < order.size(); ++j) order[j] = static_cast<uint32_t>(j);
  order.swap(original_);
  return order;
}

std::vector<uint32_t> cell_order(const CellGrid& grid, const StackedCloud& queries, size_t b, int num_threads) {
  const int64_t begin = queries.offsets[b];
  const size_t n = static_cast<size_t>(queries.length(b));
  std::vector<uint64_t> keys(n);
  std::vector<uint32_t> order(n);
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (size_t i = 0; i < n; ++i) {
    keys[i] = grid.clamped_key(queries.point(static_cast<size_t>(begin) + i));
    order[i] = static_cast<uint32_t>(i);
  }
  radix_sort_pairs(keys, order, bits_for(grid.num_cells()), num_threads);
  return order;
}

std::vector<uint32_t> coherent_order(const StackedCloud& points, size_t b, int num_threads) {
  const size_t n = static_cast<size_t>(points.length(b));
  std::vector<uint32_t> order(n);
  if (n == 0) return order;
  const Box box = bounding_box(points.point(static_cast<size_t>(points.offsets[b])), n, num_threads);
  const std::unique_ptr<CellGrid> grid = CellGrid::build(points, b, edge_for_occupancy(box, n, 4.0), num_threads);
  if (grid) return cell_order(*grid, points, b, num_threads);
  for (size_t i = 0; i < n; ++i) order[i] = static_cast<uint32_t>(i);
  return order;
}

}  // namespace gcnet
