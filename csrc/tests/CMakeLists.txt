# The C++ tests of gcnet_core (cmake -DGCNET_BUILD_TESTS=ON, then ctest): each links the core
# only (no Python) and compares a kernel with an independent oracle (a known transform, a
# brute-force count or search); check.hpp is their whole framework.
set(GCNET_TESTS rigid grid search compact pair_features fpfh ransac limits)
add_custom_target(gcnet_tests)
foreach(name IN LISTS GCNET_TESTS)
  add_executable(test_${name} test_${name}.cpp)
  target_link_libraries(test_${name} PRIVATE gcnet_core)
  target_compile_options(test_${name} PRIVATE $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra>)
  add_test(NAME ${name} COMMAND test_${name})
  add_dependencies(gcnet_tests test_${name})
endforeach()
