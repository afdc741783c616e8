#include <pybind11/stl.h>

#include "conversions.hpp"
#include "gcnet/normals.hpp"
#include "gcnet/threads.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

py::array_t<float> estimate_normals(const py::array& points, const py::object& lengths, int64_t k, double radius,
                                    const py::object& orient_towards, int num_threads) {
  if (k < 1) throw std::invalid_argument("k must be >= 1, got " + std::to_string(k));
  const int threads = gcnet::resolve_num_threads(num_threads);
  const auto lens = to_lengths(lengths);
  Eigen::Vector3d viewpoint;
  const bool oriented = !orient_towards.is_none();
  if (oriented) {
    const auto v = orient_towards.cast<std::vector<double>>();
    if (v.size() != 3) throw std::invalid_argument("orient_towards must be a 3-vector");
    viewpoint = Eigen::Vector3d(v[0], v[1], v[2]);
  }
  std::vector<float> normals = with_points(points, "points", [&](const auto* data, size_t n) {
    auto offsets = gcnet::offsets_from_lengths(lens, n, "lengths");
    py::gil_scoped_release release;
    const gcnet::StackedCloud cloud = gcnet::make_stacked_cloud(data, std::move(offsets), "points", threads);
    return gcnet::estimate_normals(cloud, static_cast<size_t>(k), radius, oriented ? &viewpoint : nullptr, threads);
  });
  const auto n = static_cast<py::ssize_t>(normals.size() / 3);
  return to_numpy(std::move(normals), {n, 3});
}

}  // namespace

void bind_normals(py::module_& m) {
  m.def("estimate_normals", &estimate_normals, py::arg("points"), py::arg("lengths"), py::arg("k"),
        py::arg("radius"), py::arg("orient_towards"), py::arg("num_threads"));
}
