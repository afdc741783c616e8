# Finds the header-only nanoflann library and provides the target nanoflann::nanoflann.
# Debian's libnanoflann-dev ships only the header (no CMake package), so look for the
# upstream CMake package first and fall back to locating nanoflann.hpp.
find_package(nanoflann CONFIG QUIET)
if(TARGET nanoflann::nanoflann)
  set(nanoflann_FOUND TRUE)
  return()
endif()

find_path(NANOFLANN_INCLUDE_DIR nanoflann.hpp)
if(NOT NANOFLANN_INCLUDE_DIR)
  message(FATAL_ERROR
    "gcnet needs the nanoflann header (nanoflann.hpp). Install it with "
    "`apt-get install libnanoflann-dev` (Debian/Ubuntu) or `brew install nanoflann`, "
    "or point CMAKE_PREFIX_PATH at an installed nanoflann.")
endif()
add_library(nanoflann::nanoflann INTERFACE IMPORTED)
set_target_properties(nanoflann::nanoflann PROPERTIES
  INTERFACE_INCLUDE_DIRECTORIES "${NANOFLANN_INCLUDE_DIR}")
set(nanoflann_FOUND TRUE)
