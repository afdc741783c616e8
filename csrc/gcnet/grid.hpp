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

// Replaces the points of each occupied voxel (cell floor(p / voxel_size) of a grid anchored at
// the origin) by their barycentre, cloud by cloud. Output is sorted by voxel index
// (z, then y, then x) inside each cloud, and is bit-identical for any thread count.
// Barycentres are summed in double and rounded once to Out. `features` is N x F row-major or
// null. Instantiated for (T, Out) = (float, float), (float, double) and (double, double).
template <class Out = double, class T>
GridResultOf<Out> grid_subsample(const T* points, const std::vector<int64_t>& offsets, double voxel_size,
                                 const double* features, size_t num_features, int num_threads);

}  // namespace gcnet
