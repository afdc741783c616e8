#include <optional>
#include <type_traits>
#include <vector>

#include <pybind11/stl.h>

#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/features/normals.hpp"
#include "gcnet/features/open3d_normals.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

void check_k(int64_t k) {
  if (k < 1) throw std::invalid_argument("k must be >= 1, got " + std::to_string(k));
}

// None, or the viewpoint every normal is turned to face.
std::optional<Eigen::Vector3d> to_viewpoint(const py::object& orient_towards) {
  if (orient_towards.is_none()) return std::nullopt;
  const auto v = orient_towards.cast<std::vector<double>>();
  if (v.size() != 3) throw std::invalid_argument("orient_towards must be a 3-vector");
  return Eigen::Vector3d(v[0], v[1], v[2]);
}

py::array_t<float> estimate_normals(const py::array& points, const py::object& lengths, int64_t k, double radius,
                                    const py::object& orient_towards, int num_threads) {
  check_k(k);
  const int threads = gcnet::resolve_num_threads(num_threads);
  const auto lens = to_lengths(lengths);
  const auto viewpoint = to_viewpoint(orient_towards);
  std::vector<float> normals = with_points(points, "points", [&](const auto* data, size_t n) {
    auto offsets = gcnet::offsets_from_lengths(lens, n, "lengths");
    py::gil_scoped_release release;
    const gcnet::StackedCloud cloud = gcnet::make_stacked_cloud(data, std::move(offsets), "points", threads);
    return gcnet::estimate_normals(cloud, static_cast<size_t>(k), radius, viewpoint ? &*viewpoint : nullptr, threads);
  });
  const auto n = static_cast<py::ssize_t>(normals.size() / 3);
  return to_numpy(std::move(normals), {n, 3});
}

// Open3D's mode works on the caller's doubles: float64 points are used in place, float32
// points are widened (exactly) first, as Open3D's Vector3dVector would. Calls
// f(const double* xyz, offsets) without the GIL.
template <class F>
auto with_open3d_points(const py::array& points, const py::object& lengths, F&& f) {
  const auto lens = to_lengths(lengths);
  return with_points(points, "points", [&](const auto* data, size_t n) {
    const auto offsets = gcnet::offsets_from_lengths(lens, n, "lengths");
    using T = std::remove_cv_t<std::remove_pointer_t<decltype(data)>>;
    if constexpr (std::is_same_v<T, double>) {
      py::gil_scoped_release release;
      return f(data, offsets);
    } else {
      py::gil_scoped_release release;
      const std::vector<double> widened(data, data + 3 * n);
      return f(widened.data(), offsets);
    }
  });
}

py::array_t<double> estimate_normals_open3d(const py::array& points, const py::object& lengths, int64_t k,
                                            double radius, const py::object& orient_towards, int num_threads) {
  check_k(k);
  const int threads = gcnet::resolve_num_threads(num_threads);
  const auto viewpoint = to_viewpoint(orient_towards);
  std::vector<double> normals =
      with_open3d_points(points, lengths, [&](const double* xyz, const std::vector<int64_t>& offsets) {
        return gcnet::estimate_normals_open3d(xyz, offsets, static_cast<size_t>(k), radius,
                                              viewpoint ? &*viewpoint : nullptr, threads);
      });
  const auto n = static_cast<py::ssize_t>(normals.size() / 3);
  return to_numpy(std::move(normals), {n, 3});
}

py::tuple open3d_hybrid_neighbors(const py::array& points, const py::object& lengths, int64_t k, double radius,
                                  int num_threads) {
  check_k(k);
  const int threads = gcnet::resolve_num_threads(num_threads);
  gcnet::Open3DNeighborhoods found =
      with_open3d_points(points, lengths, [&](const double* xyz, const std::vector<int64_t>& offsets) {
        return gcnet::open3d_hybrid_neighborhoods(xyz, offsets, static_cast<size_t>(k), radius, threads);
      });
  const auto rows = static_cast<py::ssize_t>(found.counts.size());
  const auto cols = static_cast<py::ssize_t>(found.k);
  return py::make_tuple(to_numpy(std::move(found.indices), {rows, cols}), to_numpy(std::move(found.counts), {rows}));
}

}  // namespace

void bind_normals(py::module_& m) {
  m.def("estimate_normals", &estimate_normals, py::arg("points"), py::arg("lengths"), py::arg("k"), py::arg("radius"),
        py::arg("orient_towards"), py::arg("num_threads"));
  // Open3D's normals (float64, see gcnet/open3d_normals.hpp) and its hybrid neighbourhoods
  // themselves: (int32 (N, k) stacked indices padded with N, int32 (N,) counts).
  m.def("estimate_normals_open3d", &estimate_normals_open3d, py::arg("points"), py::arg("lengths"), py::arg("k"),
        py::arg("radius"), py::arg("orient_towards"), py::arg("num_threads"));
  m.def("open3d_hybrid_neighbors", &open3d_hybrid_neighbors, py::arg("points"), py::arg("lengths"), py::arg("k"),
        py::arg("radius"), py::arg("num_threads"));
}
