#pragma once
#include <stdexcept>
#include <string>

namespace gcnet {

// Bad arguments become std::invalid_argument, which pybind11 turns into ValueError.
inline void require(bool ok, const std::string& message) {
  if (!ok) throw std::invalid_argument(message);
}

}  // namespace gcnet
