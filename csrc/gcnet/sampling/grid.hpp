#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

namespace gcnet {

template <class Out>
struct GridResultOf {
  std::vector<Out> points;       // 3 * M voxel barycentres, in the caller's frame
  std::vector<double> features;  // F * M voxel means of the features (empty when F == 0)
  std::vector<int64_t> lengths;  // voxels per cloud
};
using GridResult = GridResultOf<double>;

// Which cells grid_subsample averages over, and how.
enum class GridCells {
  // Cell floor(p / voxel_size) of a grid anchored at the origin, decided in float64: the same
  // point always falls in the same voxel whatever the rest of the cloud is. Barycentres are
  // summed in float64.
  kOrigin,
  // The cells of KPConv's grid subsampling, which the KPConv, Predator and GCNet releases build
  // their pyramids with: counted from the cloud's corner floor(min / dl) * dl, with every step in
  // float32 on the cloud's own coordinates (dl = voxel_size rounded to float32), and barycentres
  // summed in float32 (in input order) and scaled by the float32 reciprocal of the count. In
  // exact arithmetic these are the origin grid's cells; the float32 steps decide on which side
  // of a face a point lying on it falls, and scans quantised to millimetres put many points
  // exactly on faces (about 8 % of a 3DMatch fragment's coordinates lie on 2.5 cm planes, and
  // the averages of such points on coarser planes), so only the same steps give the same cells.
  // A cloud reaching farther than kKPConvOwnFrameVoxels voxels from the origin, where float32
  // would lose its millimetres, is first moved by a whole number of voxels (cells unchanged in
  // exact arithmetic); its barycentres come back in the caller's frame.
  kKPConv,
};

// The order of a cloud's voxels in grid_subsample's output.
enum class GridOrder {
  // By voxel index (z, then y, then x).
  kSorted,
  // By each voxel's first point in the input: a cloud whose voxels hold one point each (one
  // already voxelised) keeps its order, as the releases take a voxelised fragment.
  kFirstPoint,
  // (GridCells::kKPConv only) The order in which KPConv's grid subsampling hands its voxels
  // back: it files the points in a std::unordered_map<size_t, ...> keyed by
  // iX + NX * iY + NX * NY * iZ (the cell counted from the cloud's corner, NX and NY the
  // corner grid's counts), in input order, and reads the voxels out in the map's iteration
  // order. That order is libstdc++'s for that sequence of insertions: the bucket of a key is
  // key % bucket count (std::hash<size_t> is the identity), its growth policy the library's.
  // The same container filled with the same keys in the same order gives it again, so built
  // with g++ (as the releases' own extension modules are) this reproduces their rows; another
  // standard library would give another permutation of the same voxels.
  kKPConvHash,
};

// Up to this many voxels from the origin, float32 resolves a coordinate to 2^-12 voxel, so
// GridCells::kKPConv computes on the caller's own coordinates, exactly as the releases do.
constexpr double kKPConvOwnFrameVoxels = 4096;

// Replaces the points of each occupied voxel by their barycentre, cloud by cloud (see
// GridCells for which voxels). Output rows follow `order` inside each cloud (see GridOrder),
// and are bit-identical for any thread count. Barycentres are rounded once to Out.
// `features` is N x F row-major or null; their means are taken in float64. With `voxel_rows`
// non-null (N entries), voxel_rows[i] is set to the row of the result (counted over the whole
// batch) that input point i was averaged into. Instantiated for (T, Out) = (float, float),
// (float, double) and (double, double).
template <class Out = double, class T>
GridResultOf<Out> grid_subsample(const T* points, const std::vector<int64_t>& offsets, double voxel_size,
                                 const double* features, size_t num_features, int num_threads,
                                 GridCells cells = GridCells::kOrigin, int64_t* voxel_rows = nullptr,
                                 GridOrder order = GridOrder::kSorted);

}  // namespace gcnet
