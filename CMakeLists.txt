cmake_minimum_required(VERSION 3.18)

# One source for the version: pyproject.toml (scikit-build-core passes it; a plain CMake build
# reads the file).
if(DEFINED SKBUILD_PROJECT_VERSION)
  set(SURFELCORE_VERSION "${SKBUILD_PROJECT_VERSION}")
else()
  file(READ "${CMAKE_CURRENT_SOURCE_DIR}/pyproject.toml" _pyproject)
  string(REGEX MATCH "\nversion = \"([0-9]+\\.[0-9]+\\.[0-9]+)\"" _match "${_pyproject}")
  if(NOT CMAKE_MATCH_1)
    message(FATAL_ERROR "no version = \"X.Y.Z\" line in pyproject.toml")
  endif()
  set(SURFELCORE_VERSION "${CMAKE_MATCH_1}")
endif()
project(surfelcore VERSION ${SURFELCORE_VERSION} LANGUAGES CXX)

# Release unless the caller asked for something else (never override an explicit choice).
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
  set_property(CACHE CMAKE_BUILD_TYPE PROPERTY STRINGS Debug Release RelWithDebInfo MinSizeRel)
endif()

option(SURFELCORE_MARCH_NATIVE "Compile for the build machine's CPU (never for wheels)" OFF)
option(SURFELCORE_WERROR "Treat warnings as errors (CI)" OFF)
option(SURFELCORE_BUILD_PYTHON "Build the Python extension modules" ON)
option(SURFELCORE_BUILD_PCL_MODULE "Build surfelcore._pcl (PCL readers and reference implementations)" ON)
option(SURFELCORE_BUILD_TESTS "Build the C++ tests (GoogleTest) and register them with ctest" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

# --- dependencies: Debian packages, with their names in the error message ---------------------
find_package(Eigen3 3.3 CONFIG QUIET)
if(NOT Eigen3_FOUND)
  message(FATAL_ERROR "Eigen3 not found: apt-get install libeigen3-dev")
endif()
find_package(OpenMP QUIET)
if(NOT OpenMP_CXX_FOUND)
  message(FATAL_ERROR "OpenMP not found: apt-get install build-essential (g++ with libgomp)")
endif()
find_package(flann CONFIG QUIET)
if(NOT flann_FOUND)
  message(FATAL_ERROR "FLANN not found: apt-get install libflann-dev liblz4-dev")
endif()

# --- the C++ core: no Python headers ----------------------------------------------------------
add_library(surfelcore_core STATIC
  cpp/surfelcore/threads.cpp
  cpp/surfelcore/voxel_grid.cpp
  cpp/surfelcore/normals.cpp
  cpp/surfelcore/radius.cpp
  cpp/surfelcore/sampling.cpp
  cpp/surfelcore/nearest_k.cpp
  cpp/surfelcore/anchor_conv.cpp
  cpp/surfelcore/interpolation.cpp
  cpp/surfelcore/matching.cpp
  cpp/surfelcore/pipeline.cpp
  cpp/surfelcore/registration.cpp
)
target_include_directories(surfelcore_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/cpp)
target_link_libraries(surfelcore_core PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX PRIVATE flann::flann_cpp)
target_compile_options(surfelcore_core PRIVATE -Wall -Wextra -Wpedantic)
# Products rounded before their sums, as torch rounds the form this kernel replaces (bitwise).
set_source_files_properties(cpp/surfelcore/interpolation.cpp PROPERTIES COMPILE_OPTIONS
  -ffp-contract=off)
# The sampler's distances rounded alike in its baseline and AVX2 clones (the same picks).
set_source_files_properties(cpp/surfelcore/sampling.cpp PROPERTIES COMPILE_OPTIONS
  -ffp-contract=off)
# The matching's exponential rounded alike in its baseline and AVX2 clones, and vectorised
# (GCC converts no float to int in vectors under the default -ftrapping-math).
set_source_files_properties(cpp/surfelcore/matching.cpp PROPERTIES COMPILE_OPTIONS
  "-ffp-contract=off;-fno-trapping-math")
if(SURFELCORE_WERROR)
  target_compile_options(surfelcore_core PRIVATE -Werror)
endif()
if(SURFELCORE_MARCH_NATIVE)
  target_compile_options(surfelcore_core PRIVATE -march=native)
endif()

# --- C++ tests (`make cpp-test`); off by default so that wheels do not need GoogleTest --------
if(SURFELCORE_BUILD_TESTS)
  find_package(GTest CONFIG QUIET)
  if(NOT GTest_FOUND)
    message(FATAL_ERROR "GoogleTest not found: apt-get install libgtest-dev")
  endif()
  enable_testing()
  include(GoogleTest)
  add_executable(surfelcore_tests
    tests/cpp/test_voxel_grid.cpp
    tests/cpp/test_normals.cpp
    tests/cpp/test_registration.cpp
    tests/cpp/test_nearest_k.cpp
    tests/cpp/test_anchor_conv.cpp
    tests/cpp/test_interpolation.cpp
    tests/cpp/test_matching.cpp
    tests/cpp/test_pipeline.cpp
  )
  target_link_libraries(surfelcore_tests PRIVATE surfelcore_core GTest::gtest_main)
  target_compile_options(surfelcore_tests PRIVATE -Wall -Wextra)
  # The real scans the tests read when present ($SURFELCORE_SHARED_DATA overrides it).
  target_compile_definitions(surfelcore_tests PRIVATE
    SURFELCORE_TEST_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/../shared/data")
  gtest_discover_tests(surfelcore_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
endif()

if(NOT SURFELCORE_BUILD_PYTHON)
  return()
endif()

# --- Python modules -----------------------------------------------------------------------------
find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

pybind11_add_module(_core MODULE
  bindings/module.cpp
  bindings/preprocess.cpp
  bindings/registration.cpp
  bindings/network.cpp
)
target_link_libraries(_core PRIVATE surfelcore_core)
target_compile_definitions(_core PRIVATE
  SURFELCORE_VERSION="${PROJECT_VERSION}"
  SURFELCORE_BUILD_TYPE="${CMAKE_BUILD_TYPE}"
  SURFELCORE_COMPILER="${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION}")
install(TARGETS _core LIBRARY DESTINATION surfelcore)

# PCL's I/O drags VTK, Boost and OpenNI into the process, so it lives in its own module that
# Python loads on first use; `import surfelcore` never touches it.
if(SURFELCORE_BUILD_PCL_MODULE)
  # Debian's VTK config (pulled in by PCL's io component) references MPI::MPI_C without finding it.
  enable_language(C)
  find_package(MPI QUIET COMPONENTS C)
  find_package(PCL 1.10 QUIET COMPONENTS common io features kdtree search filters)
  if(NOT PCL_FOUND)
    message(FATAL_ERROR "PCL not found: apt-get install libpcl-dev "
                        "(or configure with -DSURFELCORE_BUILD_PCL_MODULE=OFF)")
  endif()
  pybind11_add_module(_pcl MODULE bindings/pcl_module.cpp)
  target_include_directories(_pcl SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(_pcl PRIVATE ${PCL_DEFINITIONS})
  # The core for its thread cap only (one rule for both modules).
  target_link_libraries(_pcl PRIVATE surfelcore_core ${PCL_LIBRARIES} OpenMP::OpenMP_CXX)
  install(TARGETS _pcl LIBRARY DESTINATION surfelcore)
endif()
