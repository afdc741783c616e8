#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

namespace gcnet {

template <class Out>
struct GridResultOf {
  std::vector<Out> points;        // 3 * M voxel barycentres, in the caller's frame
  std::vector<double> features;   // F * M voxel means of the features (empty when F == 0)
  std::vector<int64_t> lengths;   // voxels per cloud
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

// Up to this many voxels from the origin, float32 resolves a coordinate to 2^-12 voxel, so
// GridCells::kKPConv computes on the caller's own coordinates, exactly as the releases do.
constexpr double kKPConvOwnFrameVoxels = 4096;

// Replaces the points of each occupied voxel by their barycentre, cloud by cloud (see
// GridCells for which voxels). Output is sorted by voxel index (z, then y, then x) inside
// each cloud, and is bit-identical for any thread count. Barycentres are rounded once to Out.
// `features` is N x F row-major or null; their means are taken in float64. With `voxel_rows`
// non-null (N entries), voxel_rows[i] is set to the row of the result (counted over the whole
// batch) that input point i was averaged into. Instantiated for (T, Out) = (float, float),
// (float, double) and (double, double).
template <class Out = double, class T>
GridResultOf<Out> grid_subsample(const T* points, const std::vector<int64_t>& offsets, double voxel_size,
                                 const double* features, size_t num_features, int num_threads,
                                 GridCells cells = GridCells::kOrigin, int64_t* voxel_rows = nullptr);

}  // namespace gcnet
