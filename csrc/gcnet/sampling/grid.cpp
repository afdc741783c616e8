#include "gcnet/sampling/grid.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <type_traits>
#include <unordered_map>

#include "gcnet/core/errors.hpp"
#include "gcnet/core/stacked_cloud.hpp"
#include "gcnet/core/uninitialized.hpp"
#include "gcnet/core/radix_sort.hpp"

namespace gcnet {
namespace {

// Voxel coordinates must fit comfortably in int64 and the flattened key in uint64.
constexpr double kMaxVoxelCoordinate = 4.0e18;

// Fewer points than this and a second thread costs more to wake than it saves.
constexpr int64_t kParallelPoints = int64_t{1} << 16;

// x * (1 / voxel_size) is within two ulps of the float64 quotient x / voxel_size, so the two
// floors agree unless the product lies within a few ulps of an integer. Points that close to
// a voxel face (about 1e-15 of the coordinate) are redone with the division, which is what
// defines the voxel, at a fraction of its cost for the others.
constexpr double kFaceTolerance = 1e-15;

// The voxels of one cloud: cell c of the origin-anchored grid has key
// (c0 - lo0) + size0 * ((c1 - lo1) + size1 * (c2 - lo2)), below 2^key_bits.
struct VoxelGrid {
  int64_t lo[3], size[3];
  int key_bits;
};

// The grid of one cloud whose voxel coordinates span [lo[d], hi[d]] per axis (floors, as
// doubles); `extent` (the largest coordinate magnitude) only words the error messages.
VoxelGrid voxel_grid_between(const double lo[3], const double hi[3], double voxel_size, double extent, size_t cloud) {
  VoxelGrid grid;
  long double cells = 1;
  for (int d = 0; d < 3; ++d) {
    if (!(std::fabs(lo[d]) < kMaxVoxelCoordinate && std::fabs(hi[d]) < kMaxVoxelCoordinate)) {
      std::ostringstream msg;
      msg << "grid_subsample: voxel_size=" << voxel_size << " is too small for coordinates of magnitude " << extent
          << " (voxel index overflows int64)";
      throw std::invalid_argument(msg.str());
    }
    grid.lo[d] = static_cast<int64_t>(lo[d]);
    grid.size[d] = static_cast<int64_t>(hi[d]) - grid.lo[d] + 1;
    cells *= static_cast<long double>(grid.size[d]);
  }
  if (cells > 9.2e18L) {
    std::ostringstream msg;
    msg << "grid_subsample: voxel_size=" << voxel_size << " is too small for cloud " << cloud << " (a " << grid.size[0]
        << " x " << grid.size[1] << " x " << grid.size[2] << " grid does not fit a 64-bit voxel key)";
    throw std::invalid_argument(msg.str());
  }
  grid.key_bits = 0;
  while (grid.key_bits < 64 && static_cast<long double>(std::ldexp(1.0L, grid.key_bits)) < cells) ++grid.key_bits;
  return grid;
}

double magnitude_of(const Bounds& bounds) {
  double m = 0;
  for (int d = 0; d < 3; ++d) m = std::max({m, std::fabs(bounds.lo[d]), std::fabs(bounds.hi[d])});
  return m;
}

VoxelGrid voxel_grid_of(const Bounds& bounds, double voxel_size, size_t cloud) {
  double lo[3], hi[3];
  for (int d = 0; d < 3; ++d) {
    lo[d] = std::floor(bounds.lo[d] / voxel_size);
    hi[d] = std::floor(bounds.hi[d] / voxel_size);
  }
  return voxel_grid_between(lo, hi, voxel_size, magnitude_of(bounds), cloud);
}

// floor(q) as an integer, |q| < 2^63, in a form the compiler vectorises (std::floor is not,
// as long as floating-point exceptions are respected).
inline int64_t floor_to_int64(double q) {
  const int64_t truncated = static_cast<int64_t>(q);
  return truncated - (q < static_cast<double>(truncated));
}

// The word voxel_keys writes for point i in cell `cell`: its key, packed above i when kPackIndex.
template <bool kPackIndex>
inline uint64_t word_of_cell(const int64_t* cell, const VoxelGrid& grid, int64_t i) {
  const uint64_t key = static_cast<uint64_t>(cell[0] - grid.lo[0]) +
                       static_cast<uint64_t>(grid.size[0]) *
                           (static_cast<uint64_t>(cell[1] - grid.lo[1]) +
                            static_cast<uint64_t>(grid.size[1]) * static_cast<uint64_t>(cell[2] - grid.lo[2]));
  return kPackIndex ? pack_key_index(key, static_cast<uint32_t>(i)) : key;
}

// What voxel_keys_of_block writes for a point that lies near a voxel face. No key is this
// large: keys stay below 2^63, and packed words hold an index below 2^32 - 1.
constexpr uint64_t kNearFace = ~uint64_t{0};

// Writes out[i] = the key of point i's voxel for the points [begin, end), packed above the
// index i when kPackIndex. The keys come from the product with `inverse`; a point so near a
// voxel face that the product and the division (which defines the voxel) could disagree gets
// kNearFace instead, and the return value says whether there is any.
template <bool kPackIndex, class T>
bool voxel_keys_of_block(const T* __restrict points, int64_t begin, int64_t end, double inverse, const VoxelGrid& grid,
                         uint64_t* __restrict out) {
  int any_near_face = 0;
  for (int64_t i = begin; i < end; ++i) {
    int64_t cell[3];
    int near_face = 0;
    for (int d = 0; d < 3; ++d) {
      // q - trunc(q) is exact (Sterbenz), and q shares the quotient's sign, so only a
      // fraction near 0 or 1 away from the origin can put the two in different voxels.
      const double q = static_cast<double>(points[3 * i + d]) * inverse;
      const int64_t truncated = static_cast<int64_t>(q);
      const double fraction = q - static_cast<double>(truncated);
      const double slack = std::fabs(q) * kFaceTolerance;
      const double distance = std::fabs(fraction);
      near_face |= (distance < slack) | (distance > 1.0 - slack);
      cell[d] = truncated - (fraction < 0);
    }
    // kNearFace when near: no branch
    out[i] = word_of_cell<kPackIndex>(cell, grid, i) | (uint64_t{0} - static_cast<uint64_t>(near_face));
    any_near_face |= near_face;
  }
  return any_near_face;
}

// out[i] = the key of point i's voxel (packed above i when kPackIndex), for points [0, n).
// Real scans often hold exact multiples of the voxel size (a TSDF mesh's vertices lie on its
// grid planes), so the points near a face are redone with the division, block by block.
template <bool kPackIndex, class T>
void voxel_keys(const T* points, int64_t n, double voxel_size, const VoxelGrid& grid, int num_threads, uint64_t* out) {
  constexpr int64_t kBlock = 32;
  const double inverse = 1.0 / voxel_size;
  const int64_t blocks = (n + kBlock - 1) / kBlock;
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t k = 0; k < blocks; ++k) {
    const int64_t begin = k * kBlock, end = std::min(n, begin + kBlock);
    if (!voxel_keys_of_block<kPackIndex>(points, begin, end, inverse, grid, out)) continue;
    for (int64_t i = begin; i < end; ++i) {
      if (out[i] != kNearFace) continue;
      int64_t cell[3];
      for (int d = 0; d < 3; ++d) cell[d] = floor_to_int64(static_cast<double>(points[3 * i + d]) / voxel_size);
      out[i] = word_of_cell<kPackIndex>(cell, grid, i);
    }
  }
}

// The cell of coordinate x in GridCells::kKPConv: both steps rounded to float32, as in the
// releases (the quotient is a float, so its floor is exact).
inline int64_t kpconv_cell(float x, float origin, float voxel) {
  const float q = (x - origin) / voxel;
  return floor_to_int64(static_cast<double>(q));
}

// out[i] = the key of the kKPConv cell of float32 point i (packed above i when kPackIndex).
template <bool kPackIndex>
void kpconv_voxel_keys(const float* __restrict points, int64_t n, const float origin[3], float voxel,
                       const VoxelGrid& grid, int num_threads, uint64_t* __restrict out) {
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t i = 0; i < n; ++i) {
    int64_t cell[3];
    for (int d = 0; d < 3; ++d) cell[d] = kpconv_cell(points[3 * i + d], origin[d], voxel);
    out[i] = word_of_cell<kPackIndex>(cell, grid, i);
  }
}

// A voxel's barycentre from the sum of its `count` points: float64 divides, float32 (KPConv)
// multiplies by the float32 reciprocal of the count.
inline double mean_of(double sum, int64_t count) { return sum / static_cast<double>(count); }
inline float mean_of(float sum, int64_t count) { return sum * static_cast<float>(1.0 / static_cast<double>(count)); }

// Appends the barycentre (and mean features) of every run of equal keys in the sorted order
// j -> (key_at(j), index_at(j)) to `result`; returns the number of voxels. Coordinates are summed
// in Acc, and `shift` (null for none) is added to each barycentre. One thread sums a voxel's
// points in sorted order, which the stable sort makes their input order: any thread count gives
// the same bits. With `voxel_rows`, voxel_rows[i] = the result row that point i went into; with
// `firsts`, firsts[v] = the input index of the first point of the cloud's v-th voxel.
template <class Acc, class T, class Out, class KeyAt, class IndexAt>
int64_t average_voxels(const T* points, const double* shift, const double* features, size_t num_features, int64_t n,
                       KeyAt key_at, IndexAt index_at, GridResultOf<Out>& result, int64_t* voxel_rows,
                       std::vector<uint32_t>* firsts, int num_threads) {
  // Thread t takes the runs that start in [share[t], share[t + 1]).
  std::vector<int64_t> share(num_threads + 1, n), voxels_before(num_threads + 1, 0);
  for (int t = 0; t < num_threads; ++t) {
    int64_t j = std::max(n * t / num_threads, t ? share[t - 1] : 0);
    while (j > 0 && j < n && key_at(j) == key_at(j - 1)) ++j;
    share[t] = j;
  }
#pragma omp parallel for num_threads(num_threads) schedule(static, 1)
  for (int t = 0; t < num_threads; ++t) {
    int64_t runs = share[t] < share[t + 1];
    for (int64_t j = share[t] + 1; j < share[t + 1]; ++j) runs += key_at(j) != key_at(j - 1);
    voxels_before[t + 1] = runs;
  }
  for (int t = 0; t < num_threads; ++t) voxels_before[t + 1] += voxels_before[t];
  const int64_t m = voxels_before[num_threads];

  const size_t out_begin = result.points.size() / 3;
  result.points.resize(3 * (out_begin + m));
  result.features.resize(num_features * (out_begin + m));
  if (firsts) firsts->resize(m);
#pragma omp parallel for num_threads(num_threads) schedule(static, 1)
  for (int t = 0; t < num_threads; ++t) {
    int64_t row = static_cast<int64_t>(out_begin) + voxels_before[t];
    Out* out_point = result.points.data() + 3 * row;
    double* out_feature = result.features.data() + num_features * row;
    for (int64_t j = share[t], end = share[t + 1]; j < end; out_point += 3, out_feature += num_features, ++row) {
      const uint64_t key = key_at(j);
      const int64_t first = j;
      if (firsts) (*firsts)[row - out_begin] = static_cast<uint32_t>(index_at(first));
      Acc sum[3] = {0, 0, 0};
      for (; j < end && key_at(j) == key; ++j) {
        const T* p = points + 3 * static_cast<int64_t>(index_at(j));
        for (int d = 0; d < 3; ++d) sum[d] += static_cast<Acc>(p[d]);
      }
      for (int d = 0; d < 3; ++d) {
        const Acc mean = mean_of(sum[d], j - first);
        out_point[d] = static_cast<Out>(shift ? static_cast<double>(mean) + shift[d] : mean);
      }
      if (voxel_rows)
        for (int64_t k = first; k < j; ++k) voxel_rows[index_at(k)] = row;
      if (num_features) {
        const double count = static_cast<double>(j - first);
        std::fill(out_feature, out_feature + num_features, 0.0);
        for (int64_t k = first; k < j; ++k) {
          const double* src = features + num_features * static_cast<int64_t>(index_at(k));
          for (size_t c = 0; c < num_features; ++c) out_feature[c] += src[c];
        }
        for (size_t c = 0; c < num_features; ++c) out_feature[c] /= count;
      }
    }
  }
  return m;
}

// Sorts the n points of one cloud by the voxel keys write_keys(std::bool_constant<packed>,
// out) writes and appends their voxels to `result` (see average_voxels); returns the count.
template <class Acc, class T, class Out, class WriteKeys>
int64_t sort_and_average(const T* points, const double* shift, const double* features, size_t num_features, int64_t n,
                         const VoxelGrid& grid, WriteKeys write_keys, GridResultOf<Out>& result, int64_t* voxel_rows,
                         std::vector<uint32_t>* firsts, int num_threads) {
  if (grid.key_bits <= 64 - kPackedIndexBits) {
    PackedWords words(n);
    write_keys(std::true_type{}, words.data());
    radix_sort_packed(words, grid.key_bits, num_threads);
    return average_voxels<Acc>(
        points, shift, features, num_features, n, [&](int64_t j) { return packed_key(words[j]); },
        [&](int64_t j) { return packed_index(words[j]); }, result, voxel_rows, firsts, num_threads);
  }
  std::vector<uint64_t> keys(n);
  std::vector<uint32_t> order(n);
  write_keys(std::false_type{}, keys.data());
  for (int64_t i = 0; i < n; ++i) order[i] = static_cast<uint32_t>(i);
  radix_sort_pairs(keys, order, grid.key_bits, num_threads);
  return average_voxels<Acc>(
      points, shift, features, num_features, n, [&](int64_t j) { return keys[j]; }, [&](int64_t j) { return order[j]; },
      result, voxel_rows, firsts, num_threads);
}

// The cloud's voxels (rows of the sorted order) by their first point: order[k] = the sorted row
// that goes to place k. `firsts` are distinct input indices below n (a voxel's first point).
std::vector<uint32_t> first_point_order(const std::vector<uint32_t>& firsts, int64_t n) {
  constexpr uint32_t kNone = std::numeric_limits<uint32_t>::max();
  std::vector<uint32_t> voxel_of(static_cast<size_t>(n), kNone);
  for (size_t v = 0; v < firsts.size(); ++v) voxel_of[firsts[v]] = static_cast<uint32_t>(v);
  std::vector<uint32_t> order;
  order.reserve(firsts.size());
  for (uint32_t v : voxel_of)
    if (v != kNone) order.push_back(v);
  return order;
}

// Moves the cloud's voxel rows [out_begin, out_begin + m) so that place k holds sorted row
// order[k], and renumbers the voxel_rows entries of its n points (null: none) to match.
template <class Out>
void permute_voxels(GridResultOf<Out>& result, size_t out_begin, const std::vector<uint32_t>& order,
                    size_t num_features, int64_t* voxel_rows, int64_t n) {
  const size_t m = order.size();
  const std::vector<Out> points(result.points.begin() + 3 * out_begin, result.points.begin() + 3 * (out_begin + m));
  for (size_t k = 0; k < m; ++k)
    for (int d = 0; d < 3; ++d) result.points[3 * (out_begin + k) + d] = points[3 * order[k] + d];
  if (num_features) {
    const std::vector<double> features(result.features.begin() + num_features * out_begin,
                                       result.features.begin() + num_features * (out_begin + m));
    for (size_t k = 0; k < m; ++k)
      std::copy_n(features.begin() + num_features * order[k], num_features,
                  result.features.begin() + num_features * (out_begin + k));
  }
  if (voxel_rows) {
    std::vector<int64_t> place(m);
    for (size_t k = 0; k < m; ++k) place[order[k]] = static_cast<int64_t>(out_begin + k);
    for (int64_t i = 0; i < n; ++i) voxel_rows[i] = place[static_cast<size_t>(voxel_rows[i]) - out_begin];
  }
}

// The release's binaries are built with g++, so their order is libstdc++'s; another standard
// library iterates its maps in another order and would give other rows without any error.
#if !defined(__GLIBCXX__)
#warning "GridOrder::kKPConvHash follows libstdc++'s unordered_map order: this standard library differs"
#endif

// The iteration order of a default-constructed std::unordered_map<size_t, ...> into which
// keys[v] were inserted for v in `insertion` (GridOrder::kKPConvHash): order[k] = the voxel
// the map visits k-th. Looking keys up does not change a map, so only the first insertion of
// each key counts: the release's loop over all points inserts exactly these keys in this order.
std::vector<uint32_t> unordered_map_order(const std::vector<size_t>& keys, const std::vector<uint32_t>& insertion) {
  std::unordered_map<size_t, uint32_t> map;  // no reserve(): the release's map grows from empty
  for (uint32_t v : insertion) map.emplace(keys[v], v);
  std::vector<uint32_t> order;
  order.reserve(map.size());
  for (const auto& entry : map) order.push_back(entry.second);
  return order;
}

// One cloud in GridCells::kKPConv (see there).
template <class T, class Out>
int64_t kpconv_subsample_cloud(const T* cloud, int64_t n, const Bounds& bounds, double voxel_size,
                               const double* features, size_t num_features, GridResultOf<Out>& result,
                               int64_t* voxel_rows, GridOrder row_order, size_t cloud_index, int num_threads) {
  // A far cloud moves by a whole number of voxels, so float32 keeps its millimetres.
  double shift[3] = {0, 0, 0};
  const bool far = magnitude_of(bounds) > kKPConvOwnFrameVoxels * voxel_size;
  if (far)
    for (int d = 0; d < 3; ++d)
      shift[d] = voxel_size * std::nearbyint(0.5 * (bounds.lo[d] + bounds.hi[d]) / voxel_size);
  UninitVector<float> local(3 * n);
#pragma omp parallel for num_threads(num_threads) schedule(static)
  for (int64_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) local[3 * i + d] = static_cast<float>(static_cast<double>(cloud[3 * i + d]) - shift[d]);

  // The corner floor(min / dl) * dl, each step in float32.
  const float voxel = static_cast<float>(voxel_size);
  const float inverse = 1.0f / voxel;
  const Bounds box = bounds_of(local.data(), 0, n, num_threads);
  float origin[3];
  double lo[3], hi[3];
  for (int d = 0; d < 3; ++d) {
    const float low = static_cast<float>(box.lo[d]), high = static_cast<float>(box.hi[d]);
    origin[d] = std::floor(low * inverse) * voxel;
    // rounding is monotonic, so the cells of the extreme coordinates bound every cell
    lo[d] = static_cast<double>(kpconv_cell(low, origin[d], voxel));
    hi[d] = static_cast<double>(kpconv_cell(high, origin[d], voxel));
  }
  const VoxelGrid grid = voxel_grid_between(lo, hi, voxel_size, magnitude_of(bounds), cloud_index);
  auto write_keys = [&](auto packed, uint64_t* out) {
    kpconv_voxel_keys<decltype(packed)::value>(local.data(), n, origin, voxel, grid, num_threads, out);
  };
  const size_t out_begin = result.points.size() / 3;
  std::vector<uint32_t> firsts;
  const int64_t m =
      sort_and_average<float>(local.data(), far ? shift : nullptr, features, num_features, n, grid, write_keys, result,
                              voxel_rows, row_order == GridOrder::kSorted ? nullptr : &firsts, num_threads);
  if (row_order == GridOrder::kSorted) return m;
  std::vector<uint32_t> order = first_point_order(firsts, n);
  if (row_order == GridOrder::kKPConvHash) {
    // The release's key of each voxel, from its first point's cell: iX + NX * iY + NX * NY * iZ
    // in size_t arithmetic. A cell one below the corner (float rounding can put the lowest
    // points there) wraps, as the release's conversion of a negative float to size_t does on
    // x86-64.
    const size_t nx = static_cast<size_t>(static_cast<int64_t>(hi[0])) + 1;
    const size_t ny = static_cast<size_t>(static_cast<int64_t>(hi[1])) + 1;
    std::vector<size_t> keys(firsts.size());
    for (size_t v = 0; v < firsts.size(); ++v) {
      size_t cell[3];
      for (int d = 0; d < 3; ++d)
        cell[d] = static_cast<size_t>(kpconv_cell(local[3 * size_t{firsts[v]} + d], origin[d], voxel));
      keys[v] = cell[0] + nx * cell[1] + nx * ny * cell[2];
    }
    order = unordered_map_order(keys, order);
  }
  permute_voxels(result, out_begin, order, num_features, voxel_rows, n);
  return m;
}

}  // namespace

template <class Out, class T>
GridResultOf<Out> grid_subsample(const T* points, const std::vector<int64_t>& offsets, double voxel_size,
                                 const double* features, size_t num_features, int num_threads, GridCells cells,
                                 int64_t* voxel_rows, GridOrder order) {
  require(std::isfinite(voxel_size) && voxel_size > 0, "voxel_size must be a positive finite number");
  require(order != GridOrder::kKPConvHash || cells == GridCells::kKPConv,
          "grid_subsample: the KPConv hash-map row order needs KPConv's cells");
  require(cells != GridCells::kKPConv || voxel_size <= kMaxCoordinate,
          "voxel_size must be at most 1e+12 with KPConv's cells (they are computed in float32)");
  const size_t num_clouds = offsets.size() - 1;
  GridResultOf<Out> result;
  result.lengths.assign(num_clouds, 0);

  for (size_t b = 0; b < num_clouds; ++b) {
    const int64_t begin = offsets[b], end = offsets[b + 1];
    const int64_t n = end - begin;
    if (n == 0) continue;
    require(n <= static_cast<int64_t>(std::numeric_limits<uint32_t>::max()),
            "grid_subsample: a cloud may hold at most 2^32 - 1 points");
    const int threads = n < kParallelPoints ? 1 : num_threads;
    const Bounds bounds = bounds_of(points, begin, end, threads);
    require(bounds.finite, "points contains NaN or infinite coordinates");

    const T* cloud = points + 3 * begin;
    const double* cloud_features = features ? features + num_features * begin : nullptr;
    int64_t* cloud_rows = voxel_rows ? voxel_rows + begin : nullptr;
    if (cells == GridCells::kKPConv) {
      result.lengths[b] = kpconv_subsample_cloud(cloud, n, bounds, voxel_size, cloud_features, num_features, result,
                                                 cloud_rows, order, b, threads);
      continue;
    }
    const VoxelGrid grid = voxel_grid_of(bounds, voxel_size, b);
    auto write_keys = [&](auto packed, uint64_t* out) {
      voxel_keys<decltype(packed)::value>(cloud, n, voxel_size, grid, threads, out);
    };
    const size_t out_begin = result.points.size() / 3;
    std::vector<uint32_t> firsts;
    result.lengths[b] =
        sort_and_average<double>(cloud, nullptr, cloud_features, num_features, n, grid, write_keys, result, cloud_rows,
                                 order == GridOrder::kSorted ? nullptr : &firsts, threads);
    if (order == GridOrder::kFirstPoint)
      permute_voxels(result, out_begin, first_point_order(firsts, n), num_features, cloud_rows, n);
  }
  return result;
}

template GridResultOf<float> grid_subsample<float, float>(const float*, const std::vector<int64_t>&, double,
                                                          const double*, size_t, int, GridCells, int64_t*, GridOrder);
template GridResultOf<double> grid_subsample<double, float>(const float*, const std::vector<int64_t>&, double,
                                                            const double*, size_t, int, GridCells, int64_t*, GridOrder);
template GridResultOf<double> grid_subsample<double, double>(const double*, const std::vector<int64_t>&, double,
                                                             const double*, size_t, int, GridCells, int64_t*,
                                                             GridOrder);

}  // namespace gcnet
