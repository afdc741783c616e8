#include "gcnet/grid.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "gcnet/errors.hpp"
#include "gcnet/radix_sort.hpp"
#include "gcnet/stacked_cloud.hpp"
#include "gcnet/uninitialized.hpp"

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

VoxelGrid voxel_grid_of(const Bounds& bounds, double voxel_size, size_t cloud) {
  VoxelGrid grid;
  long double cells = 1;
  for (int d = 0; d < 3; ++d) {
    const double flo = std::floor(bounds.lo[d] / voxel_size), fhi = std::floor(bounds.hi[d] / voxel_size);
    if (!(std::fabs(flo) < kMaxVoxelCoordinate && std::fabs(fhi) < kMaxVoxelCoordinate)) {
      std::ostringstream msg;
      msg << "grid_subsample: voxel_size=" << voxel_size << " is too small for coordinates of magnitude "
          << std::max(std::fabs(bounds.lo[d]), std::fabs(bounds.hi[d])) << " (voxel index overflows int64)";
      throw std::invalid_argument(msg.str());
    }
    grid.lo[d] = static_cast<int64_t>(flo);
    grid.size[d] = static_cast<int64_t>(fhi) - grid.lo[d] + 1;
    cells *= static_cast<long double>(grid.size[d]);
  }
  if (cells > 9.2e18L) {
    std::ostringstream msg;
    msg << "grid_subsample: voxel_size=" << voxel_size << " is too small for cloud " << cloud << " (a "
        << grid.size[0] << " x " << grid.size[1] << " x " << grid.size[2] << " grid does not fit a 64-bit voxel key)";
    throw std::invalid_argument(msg.str());
  }
  grid.key_bits = 0;
  while (grid.key_bits < 64 && static_cast<long double>(std::ldexp(1.0L, grid.key_bits)) < cells) ++grid.key_bits;
  return grid;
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
bool voxel_keys_of_block(const T* __restrict points, int64_t begin, int64_t end, double inverse,
                         const VoxelGrid& grid, uint64_t* __restrict out) {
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
      for (int d = 0; d < 3; ++d)
        cell[d] = floor_to_int64(static_cast<double>(points[3 * i + d]) / voxel_size);
      out[i] = word_of_cell<kPackIndex>(cell, grid, i);
    }
  }
}

// Appends the barycentre (and mean features) of every run of equal keys in the sorted order
// j -> (key_at(j), index_at(j)) to `result`; returns the number of voxels. One thread sums a
// voxel's points in sorted order, which the stable sort makes their input order: any thread
// count gives the same bits.
template <class T, class Out, class KeyAt, class IndexAt>
int64_t average_voxels(const T* points, const double* features, size_t num_features, int64_t n, KeyAt key_at,
                       IndexAt index_at, GridResultOf<Out>& result, int num_threads) {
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
#pragma omp parallel for num_threads(num_threads) schedule(static, 1)
  for (int t = 0; t < num_threads; ++t) {
    Out* out_point = result.points.data() + 3 * (out_begin + voxels_before[t]);
    double* out_feature = result.features.data() + num_features * (out_begin + voxels_before[t]);
    for (int64_t j = share[t], end = share[t + 1]; j < end; out_point += 3, out_feature += num_features) {
      const uint64_t key = key_at(j);
      const int64_t first = j;
      double sum[3] = {0, 0, 0};
      for (; j < end && key_at(j) == key; ++j) {
        const T* p = points + 3 * static_cast<int64_t>(index_at(j));
        for (int d = 0; d < 3; ++d) sum[d] += static_cast<double>(p[d]);
      }
      const double count = static_cast<double>(j - first);
      for (int d = 0; d < 3; ++d) out_point[d] = static_cast<Out>(sum[d] / count);
      if (num_features) {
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

}  // namespace

template <class Out, class T>
GridResultOf<Out> grid_subsample(const T* points, const std::vector<int64_t>& offsets, double voxel_size,
                                 const double* features, size_t num_features, int num_threads) {
  require(std::isfinite(voxel_size) && voxel_size > 0, "voxel_size must be a positive finite number");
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
    const VoxelGrid grid = voxel_grid_of(bounds, voxel_size, b);

    const T* cloud = points + 3 * begin;
    const double* cloud_features = features ? features + num_features * begin : nullptr;
    if (grid.key_bits <= 64 - kPackedIndexBits) {
      PackedWords words(n);
      voxel_keys<true>(cloud, n, voxel_size, grid, threads, words.data());
      radix_sort_packed(words, grid.key_bits, threads);
      result.lengths[b] = average_voxels(
          cloud, cloud_features, num_features, n, [&](int64_t j) { return packed_key(words[j]); },
          [&](int64_t j) { return packed_index(words[j]); }, result, threads);
    } else {
      std::vector<uint64_t> keys(n);
      std::vector<uint32_t> order(n);
      voxel_keys<false>(cloud, n, voxel_size, grid, threads, keys.data());
      for (int64_t i = 0; i < n; ++i) order[i] = static_cast<uint32_t>(i);
      radix_sort_pairs(keys, order, grid.key_bits, threads);
      result.lengths[b] = average_voxels(
          cloud, cloud_features, num_features, n, [&](int64_t j) { return keys[j]; },
          [&](int64_t j) { return order[j]; }, result, threads);
    }
  }
  return result;
}

template GridResultOf<float> grid_subsample<float, float>(const float*, const std::vector<int64_t>&, double,
                                                          const double*, size_t, int);
template GridResultOf<double> grid_subsample<double, float>(const float*, const std::vector<int64_t>&, double,
                                                            const double*, size_t, int);
template GridResultOf<double> grid_subsample<double, double>(const double*, const std::vector<int64_t>&, double,
                                                             const double*, size_t, int);

}  // namespace gcnet
