#pragma once
// numpy <-> C++ plumbing shared by the bindings. The Python layer (gcnet.geometry) has
// already validated and laid out the arrays; these checks only guard the private API.

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "gcnet/search/neighbors.hpp"

namespace gcnet_py {
namespace py = pybind11;

// Calls f(const T* data, size_t n) with T = float or double, without copying the array.
template <class F>
auto with_points(const py::array& array, const std::string& name, F&& f) {
  if (array.ndim() != 2 || array.shape(1) != 3) throw std::invalid_argument(name + " must have shape (N, 3)");
  if (!(array.flags() & py::array::c_style)) throw std::invalid_argument(name + " must be C-contiguous");
  const size_t n = static_cast<size_t>(array.shape(0));
  if (py::isinstance<py::array_t<float>>(array)) return f(static_cast<const float*>(array.data()), n);
  if (py::isinstance<py::array_t<double>>(array)) return f(static_cast<const double*>(array.data()), n);
  throw py::type_error(name + " must be float32 or float64");
}

// None (one cloud) or the per-cloud point counts of a stacked batch.
inline std::optional<std::vector<int64_t>> to_lengths(const py::object& obj) {
  if (obj.is_none()) return std::nullopt;
  auto array = py::array_t<int64_t, py::array::c_style | py::array::forcecast>::ensure(obj);
  if (!array || array.ndim() != 1) throw std::invalid_argument("lengths must be a 1-D integer array");
  return std::vector<int64_t>(array.data(), array.data() + array.size());
}

// Hands a vector to numpy without copying: the array owns the vector through a capsule.
template <class T>
py::array_t<T> to_numpy(std::vector<T>&& values, std::vector<py::ssize_t> shape) {
  auto* owned = new std::vector<T>(std::move(values));
  py::capsule free_when_done(owned, [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>(shape, owned->data(), free_when_done);
}

// The (rows, k) int32 index array of a neighbour search.
inline py::array_t<int32_t> neighbor_indices_to_numpy(gcnet::NeighborLists&& lists, py::ssize_t rows) {
  return to_numpy(std::move(lists.indices), {rows, static_cast<py::ssize_t>(lists.k)});
}

}  // namespace gcnet_py
