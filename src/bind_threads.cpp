#include <pybind11/pybind11.h>

#include "gcnet/core/threads.hpp"

namespace py = pybind11;

void bind_threads(py::module_& m) {
  m.def("set_num_threads", &gcnet::set_default_num_threads, py::arg("num_threads"));
  m.def("get_num_threads", &gcnet::default_num_threads);
}
