cmake_minimum_required(VERSION 3.20)
project(thinkproprio VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O3")
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

# Where the team's shared test data lives (tokenizer, trained tiny checkpoint). Tests that need it skip when absent.
set(TP_SHARED_DIR "${CMAKE_SOURCE_DIR}/../shared" CACHE PATH "shared/ folder with testdata")

find_package(Threads REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(SUNDIALS 6 REQUIRED COMPONENTS arkode cvode nvecserial sunnonlinsolfixedpoint)
find_package(ccd REQUIRED)
find_package(GTest REQUIRED)

# Portable baseline: plain x86-64 (SSE2). ISA kernels are separate files compiled with their own flags and
# chosen at start-up from the CPU's features (kernels/cpu_features.cpp), so one binary runs on any x86-64.
add_compile_options(-Wall -Wextra -Wno-unused-parameter)

file(GLOB TP_FORMATS   CONFIGURE_DEPENDS formats/*.cpp)
file(GLOB TP_KERNELS   CONFIGURE_DEPENDS kernels/*.cpp)
file(GLOB TP_RUNTIME   CONFIGURE_DEPENDS runtime/*.cpp runtime/samplers/*.cpp)
file(GLOB TP_CONVERTER CONFIGURE_DEPENDS converter/*.cpp)
# analysis/: episode folders, results files, selection statistics, overlays (above the runtime, used by the tools).
file(GLOB TP_ANALYSIS  CONFIGURE_DEPENDS analysis/*.cpp)

foreach(src ${TP_KERNELS})
  if(src MATCHES "_avx512\\.cpp$")
    set_source_files_properties(${src} PROPERTIES COMPILE_OPTIONS
      "-mavx512f;-mavx512bw;-mavx512vl;-mavx512dq;-mavx512vnni;-mavx512bf16;-mfma;-mf16c;-mavx2")
  elseif(src MATCHES "_avx2\\.cpp$")
    set_source_files_properties(${src} PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma;-mf16c")
  endif()
endforeach()

add_library(tp_core STATIC ${TP_FORMATS} ${TP_KERNELS} ${TP_RUNTIME} ${TP_CONVERTER} ${TP_ANALYSIS})
target_include_directories(tp_core PUBLIC ${CMAKE_SOURCE_DIR} ${CMAKE_SOURCE_DIR}/include)
target_link_libraries(tp_core PUBLIC Threads::Threads nlohmann_json::nlohmann_json Eigen3::Eigen
  ${OpenCV_LIBS} SUNDIALS::arkode SUNDIALS::cvode SUNDIALS::nvecserial SUNDIALS::sunnonlinsolfixedpoint ccd)
target_include_directories(tp_core PUBLIC ${OpenCV_INCLUDE_DIRS})

file(GLOB TP_TOOLS CONFIGURE_DEPENDS tools/*.cpp)
add_executable(thinkproprio ${TP_TOOLS})
target_link_libraries(thinkproprio PRIVATE tp_core CLI11::CLI11)
target_compile_definitions(thinkproprio PRIVATE THINKPROPRIO_SOURCE_DIR="${CMAKE_SOURCE_DIR}")

# C API example: a C program using only include/thinkproprio.h (linked as C++ for the static library's runtime).
add_executable(tp_example_predict examples/predict.c)
target_include_directories(tp_example_predict PRIVATE ${CMAKE_SOURCE_DIR}/include)
target_link_libraries(tp_example_predict PRIVATE tp_core m)
set_target_properties(tp_example_predict PROPERTIES LINKER_LANGUAGE CXX C_STANDARD 99)

# Tests: one GoogleTest executable per tests/*_test.cpp, each test case registered with CTest.
enable_testing()
include(GoogleTest)
file(GLOB TP_TESTS CONFIGURE_DEPENDS tests/*_test.cpp)
foreach(test_src ${TP_TESTS})
  get_filename_component(test_name ${test_src} NAME_WE)
  add_executable(${test_name} ${test_src} tests/test_util.cpp)
  target_link_libraries(${test_name} PRIVATE tp_core GTest::gtest GTest::gtest_main)
  target_compile_definitions(${test_name} PRIVATE
    TP_SOURCE_DIR="${CMAKE_SOURCE_DIR}" TP_SHARED_DIR="${TP_SHARED_DIR}"
    TP_BINARY_DIR="${CMAKE_BINARY_DIR}" TP_CLI="$<TARGET_FILE:thinkproprio>"
    TP_EXAMPLE_PREDICT="$<TARGET_FILE:tp_example_predict>")
  add_dependencies(${test_name} thinkproprio tp_example_predict)
  gtest_discover_tests(${test_name} DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
    PROPERTIES TIMEOUT 900)
endforeach()
