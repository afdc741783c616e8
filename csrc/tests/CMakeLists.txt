# The C++ tests of gcnet_core (cmake -DGCNET_BUILD_TESTS=ON, then ctest): each links the core
# only (no Python) and compares a kernel with an independent oracle (a known transform, a
# brute-force count or search); check.hpp is their whole framework.
set(GCNET_TESTS rigid grid search compact pair_features fpfh ransac limits nearest_features raycast)
add_custom_target(gcnet_tests)
foreach(name IN LISTS GCNET_TESTS)
  add_executable(test_${name} test_${name}.cpp)
  target_link_libraries(test_${name} PRIVATE gcnet_core)
  target_compile_options(test_${name} PRIVATE $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra>)
  add_test(NAME ${name} COMMAND test_${name})
  add_dependencies(gcnet_tests test_${name})
endforeach()
# The descriptor search's oracle is the search it replaced: compiled as the core's search is
# (fused multiply-adds where the CPU has them), so that both must agree bit for bit.
set_source_files_properties(test_nearest_features.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=fast;-Wno-psabi")
# The AVX-512 tile shape (12 queries x 2 groups of 16 refs, the generic tile code) on whatever CPU
# runs the tests: the search compiled into the test itself, without the core's copy.
add_executable(test_nearest_features_tile12x2 test_nearest_features.cpp ../gcnet/registration/feature_match.cpp)
target_include_directories(test_nearest_features_tile12x2 PRIVATE ${PROJECT_SOURCE_DIR}/csrc)
target_link_libraries(test_nearest_features_tile12x2 PRIVATE Eigen3::Eigen OpenMP::OpenMP_CXX)
target_compile_definitions(test_nearest_features_tile12x2 PRIVATE GCNET_NN_TILE_ROWS=12 GCNET_NN_TILE_GROUPS=2)
target_compile_options(test_nearest_features_tile12x2 PRIVATE -O3 -ffp-contract=fast -Wno-psabi -Wall -Wextra)
add_test(NAME nearest_features_tile12x2 COMMAND test_nearest_features_tile12x2)
add_dependencies(gcnet_tests test_nearest_features_tile12x2)
