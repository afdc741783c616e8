#pragma once
// A batch of point clouds stacked into one array (KPConv style), each cloud re-centred on its
// own centre and stored as float32. float32 keeps only ~7 digits, so coordinates far from the
// origin (a LiDAR map at kilometre offsets) would lose millimetres; re-centring first keeps
// every distance computation accurate. Centres are kept in double to map results back.

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace gcnet {

struct StackedCloud {
  std::vector<float> xyz;                // 3 * size(), relative to the cloud's centre
  std::vector<int64_t> offsets;          // num_clouds() + 1 prefix sums of the lengths
  std::vector<Eigen::Vector3d> centres;  // one per cloud, in the caller's frame

  size_t size() const { return offsets.empty() ? 0 : static_cast<size_t>(offsets.back()); }
  size_t num_clouds() const { return centres.size(); }
  int64_t length(size_t b) const { return offsets[b + 1] - offsets[b]; }
  const float* point(size_t i) const { return xyz.data() + 3 * i; }
};

// Prefix sums of `lengths`, checked against the number of points. No lengths means one cloud
// holding all n points; an empty vector means a batch of no clouds. `name` is the argument
// name used in error messages.
std::vector<int64_t> offsets_from_lengths(const std::optional<std::vector<int64_t>>& lengths, size_t n,
                                          const std::string& name);

// The axis-aligned bounds of points [begin, end), in double, and whether every coordinate
// is finite (NaN never wins a min/max, so it must be checked on its own).
struct Bounds {
  double lo[3], hi[3];
  bool finite;
};
template <class T>
Bounds bounds_of(const T* points, int64_t begin, int64_t end, int num_threads);

// Refuses (naming `name`) a cloud whose bounds reach farther than kMaxCoordinate from `centre`
// (the frame it is searched in): float32 cannot hold its squared distances.
void require_float32_extent(const Bounds& bounds, const double centre[3], const std::string& name);

// Re-centres each cloud on the middle of its bounding box and checks that every coordinate is
// finite and, re-centred, within kMaxCoordinate (errors name `name`). With `centres` given (one
// per cloud), those are used instead: queries must share the centres of the supports they are
// searched against.
template <class T>
StackedCloud make_stacked_cloud(const T* points, std::vector<int64_t> offsets, const std::string& name, int num_threads,
                                const std::vector<Eigen::Vector3d>* centres = nullptr);

// Maps the relative coordinates back into the caller's frame.
std::vector<double> absolute_coordinates(const StackedCloud& cloud, int num_threads);

}  // namespace gcnet
