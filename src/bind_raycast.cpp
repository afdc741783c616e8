#include <memory>
#include <string>

#include "conversions.hpp"
#include "gcnet/raycast/raycast.hpp"

namespace py = pybind11;
using namespace gcnet_py;

namespace {

// gcnet.data._raycast has already converted the mesh to these layouts; the checks guard the
// private API only.
template <class T>
const T* rows_of(const py::array& array, const std::string& name, py::ssize_t columns, const char* dtype) {
  if (array.ndim() != 2 || array.shape(1) != columns)
    throw std::invalid_argument(name + " must have shape (N, " + std::to_string(columns) + ")");
  if (!(array.flags() & py::array::c_style)) throw std::invalid_argument(name + " must be C-contiguous");
  if (!py::isinstance<py::array_t<T>>(array)) throw py::type_error(name + " must be " + dtype);
  return static_cast<const T*>(array.data());
}

std::unique_ptr<gcnet::RaycastScene> make_scene(const py::array& vertices, const py::array& triangles) {
  const double* v = rows_of<double>(vertices, "vertices", 3, "float64");
  const int64_t* f = rows_of<int64_t>(triangles, "triangles", 3, "int64");
  const auto nv = static_cast<size_t>(vertices.shape(0)), nf = static_cast<size_t>(triangles.shape(0));
  py::gil_scoped_release release;
  return std::make_unique<gcnet::RaycastScene>(v, nv, f, nf);
}

// (t_hit (N,) float64, triangle (N,) int64, normal (N, 3) float64), read from the rays in place.
py::tuple cast(const gcnet::RaycastScene& scene, const py::array& rays, int num_threads) {
  if (rays.ndim() != 2 || rays.shape(1) != 6) throw std::invalid_argument("rays must have shape (N, 6)");
  if (!(rays.flags() & py::array::c_style)) throw std::invalid_argument("rays must be C-contiguous");
  const auto n = static_cast<size_t>(rays.shape(0));
  gcnet::RayHits hits;
  if (py::isinstance<py::array_t<float>>(rays)) {
    const auto* data = static_cast<const float*>(rays.data());
    py::gil_scoped_release release;
    hits = scene.cast(data, n, num_threads);
  } else if (py::isinstance<py::array_t<double>>(rays)) {
    const auto* data = static_cast<const double*>(rays.data());
    py::gil_scoped_release release;
    hits = scene.cast(data, n, num_threads);
  } else {
    throw py::type_error("rays must be float32 or float64");
  }
  const auto rows = static_cast<py::ssize_t>(n);
  return py::make_tuple(to_numpy(std::move(hits.t_hit), {rows}), to_numpy(std::move(hits.triangle), {rows}),
                        to_numpy(std::move(hits.normal), {rows, 3}));
}

}  // namespace

void bind_raycast(py::module_& m) {
  // A triangle mesh with its hierarchy, built once (without the GIL) and cast against many times.
  py::class_<gcnet::RaycastScene>(m, "RaycastScene")
      .def(py::init(&make_scene), py::arg("vertices"), py::arg("triangles"))
      .def("cast", &cast, py::arg("rays"), py::arg("num_threads"))
      .def_property_readonly("num_triangles", &gcnet::RaycastScene::num_triangles)
      .def_property_readonly("num_nodes", &gcnet::RaycastScene::num_nodes);
}
