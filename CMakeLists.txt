cmake_minimum_required(VERSION 3.18)
project(gcnet LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")

# Third-party headers come from system packages, never from this repository.
find_package(Eigen3 3.3 NO_MODULE QUIET)
if(NOT TARGET Eigen3::Eigen)
  message(FATAL_ERROR
    "gcnet needs Eigen 3.3 or newer. Install it with `apt-get install libeigen3-dev` "
    "(Debian/Ubuntu) or `pip install cmeel-eigen` and set CMAKE_PREFIX_PATH accordingly.")
endif()
find_package(nanoflann REQUIRED)   # cmake/Findnanoflann.cmake explains how to install it
find_package(OpenMP REQUIRED COMPONENTS CXX)

# pip builds gcnet from source on the machine that runs it, so by default the code is tuned
# for that CPU (AVX2/AVX-512 about halve the descriptor matching). Build a binary meant for
# other machines (a wheel, a container image) with -DGCNET_ARCH=portable.
set(GCNET_ARCH "native" CACHE STRING "CPU to tune for: native, portable, or any -march value")
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  if(NOT GCNET_ARCH STREQUAL "portable")
    include(CheckCXXCompilerFlag)
    string(MAKE_C_IDENTIFIER "GCNET_HAS_MARCH_${GCNET_ARCH}" arch_flag_works)
    check_cxx_compiler_flag("-march=${GCNET_ARCH}" ${arch_flag_works})
    if(${arch_flag_works})
      add_compile_options(-march=${GCNET_ARCH})
    else()
      message(WARNING "the compiler rejects -march=${GCNET_ARCH}; building for its default CPU")
    endif()
  endif()
  # Never fuse a*b+c into one rounding: every build then computes the same floats, whatever
  # instruction set it targets (the tests' exact identities, e.g. a x a = 0, hold everywhere).
  add_compile_options(-ffp-contract=off)
  # Except in the descriptor search, which only compares distances computed alike (whatever
  # their rounding) and is bound by arithmetic: a fused multiply-add per term is 1.5x faster.
  # (-Wno-psabi: its SIMD values never cross a library boundary, so the ABI note is moot.)
  set_source_files_properties(csrc/gcnet/registration/feature_match.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=fast;-Wno-psabi")
  # Voxel keys are a long vectorised loop of float64 conversions: on AVX-512 CPUs, 8 lanes
  # instead of 4 take ~20 % off it (the flag is a no-op elsewhere).
  set_source_files_properties(csrc/gcnet/sampling/grid.cpp PROPERTIES COMPILE_OPTIONS "-mprefer-vector-width=512")
  # Open3D's normals (open3d_normals.cpp) come out bit for bit only with the Eigen arithmetic of
  # Open3D's wheels, which target the baseline x86-64: built for an AVX2 CPU, Eigen's solver
  # rounds differently on most rows (by ~1e-15, but where the smallest eigenvalue is repeated
  # that picks another eigenvector).
  if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
    set_source_files_properties(csrc/gcnet/features/open3d_normals.cpp PROPERTIES COMPILE_OPTIONS "-march=x86-64;-mtune=generic")
  endif()
endif()

# AddressSanitizer + UndefinedBehaviorSanitizer for the core and the extension (.ci/sanitizers
# builds with it and runs the kernel and I/O tests). Any UB report aborts (no recovery). A Python
# loading the instrumented extension needs libasan (and libstdc++) in LD_PRELOAD.
option(GCNET_SANITIZE "Instrument with -fsanitize=address,undefined (a test build, not for use)" OFF)
if(GCNET_SANITIZE)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    message(FATAL_ERROR "GCNET_SANITIZE needs GCC or Clang")
  endif()
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=address,undefined)
endif()

# The C++ core: no Python, usable on its own.
add_library(gcnet_core STATIC
  csrc/gcnet/core/threads.cpp
  csrc/gcnet/core/stacked_cloud.cpp
  csrc/gcnet/search/cell_grid.cpp
  csrc/gcnet/search/neighbors.cpp
  csrc/gcnet/search/kpconv_neighbors.cpp
  csrc/gcnet/core/radix_sort.cpp
  csrc/gcnet/sampling/grid.cpp
  csrc/gcnet/sampling/pyramid.cpp
  csrc/gcnet/features/normals.cpp
  csrc/gcnet/features/open3d_normals.cpp
  csrc/gcnet/features/fpfh.cpp
  csrc/gcnet/features/ppf.cpp
  csrc/gcnet/registration/feature_match.cpp
  csrc/gcnet/registration/ransac.cpp
  csrc/gcnet/registration/icp.cpp
  csrc/gcnet/nn/kpconv_ops.cpp
  csrc/gcnet/raycast/raycast.cpp
)
target_include_directories(gcnet_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/csrc)
target_link_libraries(gcnet_core PUBLIC Eigen3::Eigen nanoflann::nanoflann OpenMP::OpenMP_CXX)
target_compile_options(gcnet_core PRIVATE
  $<$<CXX_COMPILER_ID:GNU,Clang>:-O3 -Wall -Wextra -fno-math-errno>)

option(GCNET_BUILD_PYTHON "Build the Python extension gcnet._native" ON)
if(GCNET_BUILD_PYTHON)
  find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG REQUIRED)
  pybind11_add_module(_native
    src/module.cpp
    src/bind_threads.cpp
    src/bind_grid.cpp
    src/bind_neighbors.cpp
    src/bind_normals.cpp
    src/bind_pyramid.cpp
    src/bind_features.cpp
    src/bind_ppf.cpp
    src/bind_kpconv.cpp
    src/bind_matching.cpp
    src/bind_ransac.cpp
    src/bind_raycast.cpp
  )
  target_link_libraries(_native PRIVATE gcnet_core)
  install(TARGETS _native DESTINATION gcnet)
endif()

# The C++ tests (csrc/tests, run with ctest): off for pip builds, which never run them.
#   cmake -S . -B build/tests -DGCNET_BUILD_PYTHON=OFF -DGCNET_BUILD_TESTS=ON
#   cmake --build build/tests --target gcnet_tests -j2 && ctest --test-dir build/tests
option(GCNET_BUILD_TESTS "Build the C++ tests of gcnet_core (ctest)" OFF)
if(GCNET_BUILD_TESTS)
  enable_testing()
  add_subdirectory(csrc/tests)
endif()
