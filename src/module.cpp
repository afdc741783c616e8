#include <pybind11/pybind11.h>

#include "gcnet/core/errors.hpp"

namespace py = pybind11;

void bind_threads(py::module_& m);
void bind_grid(py::module_& m);
void bind_neighbors(py::module_& m);
void bind_normals(py::module_& m);
void bind_pyramid(py::module_& m);
void bind_features(py::module_& m);
void bind_ppf(py::module_& m);
void bind_kpconv(py::module_& m);
void bind_matching(py::module_& m);
void bind_ransac(py::module_& m);
void bind_raycast(py::module_& m);

PYBIND11_MODULE(_native, m) {
  m.doc() = "gcnet's native core (private: use gcnet.geometry)";
  // A result refused for its size is a MemoryError with the core's message (what to change).
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const gcnet::ResultTooLarge& e) { PyErr_SetString(PyExc_MemoryError, e.what()); }
  });
  bind_threads(m);
  bind_grid(m);
  bind_neighbors(m);
  bind_normals(m);
  bind_pyramid(m);
  bind_features(m);
  bind_ppf(m);
  bind_kpconv(m);
  bind_matching(m);
  bind_ransac(m);
  bind_raycast(m);
}
