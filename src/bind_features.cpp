#include <pybind11/stl.h>

#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/features/fpfh.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

py::list fpfh(const py::array& points, const py::array_t<float, py::array::c_style>& normals,
              const std::vector<int64_t>& keypoints, const std::vector<double>& radii, int64_t max_neighbors,
              int num_threads) {
  const int threads = gcnet::resolve_num_threads(num_threads);
  if (normals.ndim() != 2 || normals.shape(1) != 3 || normals.shape(0) != points.shape(0))
    throw std::invalid_argument("normals must have the shape of points, (N, 3)");
  std::vector<std::vector<float>> levels = with_points(points, "points", [&](const auto* data, size_t n) {
    py::gil_scoped_release release;
    const gcnet::StackedCloud cloud = gcnet::make_stacked_cloud(data, {0, static_cast<int64_t>(n)}, "points", threads);
    return gcnet::fpfh(cloud, normals.data(), keypoints, radii, max_neighbors > 0 ? max_neighbors : 0, threads);
  });
  const auto rows = static_cast<py::ssize_t>(keypoints.empty() ? points.shape(0) : keypoints.size());
  py::list out;
  for (auto& level : levels) out.append(to_numpy(std::move(level), {rows, 33}));
  return out;
}

}  // namespace

void bind_features(py::module_& m) {
  m.def("fpfh", &fpfh, py::arg("points"), py::arg("normals"), py::arg("keypoints"), py::arg("radii"),
        py::arg("max_neighbors"), py::arg("num_threads"));
}
