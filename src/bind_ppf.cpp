#include "conversions.hpp"
#include "gcnet/core/threads.hpp"
#include "gcnet/features/ppf.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

py::tuple ppf(const py::array& points, const py::array_t<float, py::array::c_style>& normals, const py::object& lengths,
              double radius, int64_t k, int num_threads) {
  if (k < 1) throw std::invalid_argument("k must be >= 1, got " + std::to_string(k));
  if (normals.ndim() != 2 || normals.shape(1) != 3 || normals.shape(0) != points.shape(0))
    throw std::invalid_argument("normals must have the shape of points, (N, 3)");
  const int threads = gcnet::resolve_num_threads(num_threads);
  const auto lens = to_lengths(lengths);
  gcnet::PointPairFeatures result = with_points(points, "points", [&](const auto* data, size_t n) {
    auto offsets = gcnet::offsets_from_lengths(lens, n, "lengths");
    py::gil_scoped_release release;
    const gcnet::StackedCloud cloud = gcnet::make_stacked_cloud(data, std::move(offsets), "points", threads);
    return gcnet::point_pair_features(cloud, normals.data(), radius, static_cast<size_t>(k), threads);
  });
  const auto n = static_cast<py::ssize_t>(points.shape(0)), kk = static_cast<py::ssize_t>(k);
  auto features = to_numpy(std::move(result.features), {n, kk, static_cast<py::ssize_t>(gcnet::kPPFDims)});
  return py::make_tuple(neighbor_indices_to_numpy(std::move(result.neighbors), n), features);
}

}  // namespace

void bind_ppf(py::module_& m) {
  m.def("ppf", &ppf, py::arg("points"), py::arg("normals"), py::arg("lengths"), py::arg("radius"), py::arg("k"),
        py::arg("num_threads"));
}
