cmake_minimum_required(VERSION 3.20)
project(thinkproprio VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
# Hidden by default: libthinkproprio.so exports the C API only (include/thinkproprio.h marks it default visibility;
# cmake/library.cmake adds a version script and tests/library_test.cpp checks `nm -D`).
set(CMAKE_C_VISIBILITY_PRESET hidden)
set(CMAKE_CXX_VISIBILITY_PRESET hidden)
set(CMAKE_VISIBILITY_INLINES_HIDDEN ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O3")
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)


find_package(Threads REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(SUNDIALS 6 REQUIRED COMPONENTS arkode cvode nvecserial sunnonlinsolfixedpoint sunlinsoldense
  sunmatrixdense)
find_package(ccd REQUIRED)
find_package(GTest REQUIRED)
# `thinkproprio serve` (server/): Boost.Beast / Boost.Asio (header-only) and msgpack-cxx (its package is "msgpack").
find_package(Boost 1.74 REQUIRED)
find_package(msgpack REQUIRED CONFIG)

# Instrumented builds in their own folders (never the default): TP_SANITIZE (make test-sanitize: the whole suite
# under ASan + UBSan + LeakSanitizer, GCC) and TP_FUZZ (make fuzz: libFuzzer, clang). Both put the sanitizers on
# every library, tool and test, and keep frame pointers for readable reports.
option(TP_SANITIZE "build everything with -fsanitize=address,undefined" OFF)
option(TP_FUZZ "build the libFuzzer targets in fuzz/ (clang only)" OFF)
if(TP_SANITIZE OR TP_FUZZ)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=address,undefined)
endif()
if(TP_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "TP_FUZZ needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++ (make fuzz does that)")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

# Portable baseline: plain x86-64 (SSE2). ISA kernels are separate files compiled with their own flags and
# chosen at start-up from the CPU's features (kernels/cpu_features.cpp), so one binary runs on any x86-64.
add_compile_options(-Wall -Wextra -Wno-unused-parameter)

# ISA flags by file-name suffix, for any source of any folder: foo_avx512bf16.cpp gets TP_ISA_FLAGS_avx512bf16.
# A file gets exactly the instructions its suffix names, so nothing outside what its dispatch check tests for.
set(TP_ISA_FLAGS_sse42      -msse4.2)
set(TP_ISA_FLAGS_avx2       -mavx2 -mfma -mf16c)
set(TP_ISA_FLAGS_avx512     ${TP_ISA_FLAGS_avx2} -mavx512f -mavx512bw -mavx512vl -mavx512dq)
set(TP_ISA_FLAGS_avx512bf16 ${TP_ISA_FLAGS_avx512} -mavx512bf16)
set(TP_ISA_FLAGS_avx512vnni ${TP_ISA_FLAGS_avx512} -mavx512vnni)

function(tp_set_isa_flags)
  foreach(src ${ARGN})
    if(src MATCHES "_([a-z0-9]+)\\.(c|cc|cpp)$")
      set(isa ${CMAKE_MATCH_1})  # (not in the same if(): its arguments are expanded before MATCHES sets this)
      if(DEFINED TP_ISA_FLAGS_${isa})
        set_source_files_properties(${src} PROPERTIES COMPILE_OPTIONS "${TP_ISA_FLAGS_${isa}}")
      endif()
    endif()
  endforeach()
endfunction()

# The layer table (cmake/layers.cmake, the README's layout table) is checked before anything compiles: a file that
# includes a folder its row does not allow fails the build, naming the file, line and rule.
include(cmake/layers.cmake)
set(TP_LAYER_CHECKED "")
foreach(folder ${TP_LAYER_FOLDERS})
  file(GLOB_RECURSE folder_files CONFIGURE_DEPENDS ${folder}/*.h ${folder}/*.hpp ${folder}/*.c ${folder}/*.cc
       ${folder}/*.cpp)
  list(FILTER folder_files EXCLUDE REGEX "/node_modules/")
  list(APPEND TP_LAYER_CHECKED ${folder_files})
endforeach()
add_custom_command(OUTPUT ${CMAKE_BINARY_DIR}/layer_check.stamp
  COMMAND ${CMAKE_COMMAND} -DTP_ROOT=${CMAKE_SOURCE_DIR} -DTP_STAMP=${CMAKE_BINARY_DIR}/layer_check.stamp
          -P ${CMAKE_SOURCE_DIR}/cmake/check_layers.cmake
  DEPENDS ${TP_LAYER_CHECKED} cmake/layers.cmake cmake/check_layers.cmake
  COMMENT "Checking includes against the layer table (cmake/layers.cmake)" VERBATIM)
add_custom_target(tp_layer_check DEPENDS ${CMAKE_BINARY_DIR}/layer_check.stamp)

# One static library per library folder, tp_<folder>, from every .cpp under it (subfolders too), linked to exactly
# the tp_<folder> its row lists plus the given packages. A header-only folder is an INTERFACE library.
# TP_SOURCES_<folder> keeps each one's sources (for a later shared library made of the same layers).
function(tp_add_layer folder)
  cmake_parse_arguments(L "" "" "PACKAGES" ${ARGN})
  file(GLOB_RECURSE sources CONFIGURE_DEPENDS ${folder}/*.cpp)
  tp_set_isa_flags(${sources})
  if(sources)
    add_library(tp_${folder} STATIC ${sources})
    set(scope PUBLIC)
  else()
    add_library(tp_${folder} INTERFACE)
    set(scope INTERFACE)
  endif()
  target_include_directories(tp_${folder} ${scope} ${CMAKE_SOURCE_DIR})
  foreach(used ${TP_LAYER_USES_${folder}})
    if(TARGET tp_${used})
      target_link_libraries(tp_${folder} ${scope} tp_${used})
    endif()
  endforeach()
  target_link_libraries(tp_${folder} ${scope} ${L_PACKAGES})
  add_dependencies(tp_${folder} tp_layer_check)
  set(TP_SOURCES_${folder} ${sources} PARENT_SCOPE)
endfunction()

add_library(tp_include INTERFACE)  # the C header, include/thinkproprio.h
target_include_directories(tp_include INTERFACE ${CMAKE_SOURCE_DIR}/include)

tp_add_layer(base)
tp_add_layer(formats   PACKAGES nlohmann_json::nlohmann_json)
tp_add_layer(shield    PACKAGES nlohmann_json::nlohmann_json ccd)  # safety shield: scene, motion model, libccd checks
tp_add_layer(kernels   PACKAGES Threads::Threads)
# SUNDIALS: only runtime/samplers/sundials.cpp uses it (tests/sampler_test.cpp checks that no other file includes it).
tp_add_layer(runtime   PACKAGES nlohmann_json::nlohmann_json Eigen3::Eigen SUNDIALS::arkode
                                SUNDIALS::cvode SUNDIALS::nvecserial SUNDIALS::sunnonlinsolfixedpoint
                                SUNDIALS::sunlinsoldense SUNDIALS::sunmatrixdense ccd)
# tp_version() (runtime/capi.cpp) reports the project's version, the one the CMake package and thinkproprio.pc carry.
set_property(SOURCE runtime/capi.cpp APPEND PROPERTY COMPILE_DEFINITIONS TP_VERSION="${PROJECT_VERSION}")
tp_add_layer(converter PACKAGES nlohmann_json::nlohmann_json)
tp_add_layer(analysis  PACKAGES ${OpenCV_LIBS})  # image files, episode folders, overlays (used by the tools)
target_include_directories(tp_analysis PUBLIC ${OpenCV_INCLUDE_DIRS})
tp_add_layer(server    PACKAGES msgpackc-cxx Boost::headers Threads::Threads)  # the websocket policy server

# Every library layer: what the tools and tests link (the examples link the shared library).
add_library(tp_core INTERFACE)
target_link_libraries(tp_core INTERFACE tp_converter tp_analysis tp_shield tp_server)

file(GLOB TP_TOOLS CONFIGURE_DEPENDS tools/*.cpp)
add_executable(thinkproprio ${TP_TOOLS})
target_link_libraries(thinkproprio PRIVATE tp_core CLI11::CLI11)
add_dependencies(thinkproprio tp_layer_check)
target_compile_definitions(thinkproprio PRIVATE THINKPROPRIO_SOURCE_DIR="${CMAKE_SOURCE_DIR}")

# libthinkproprio.so / .a made of the runtime and the layers below it, install rules (the CLI too), the CMake
# package and thinkproprio.pc.
include(cmake/library.cmake)

# The examples (programs using only include/thinkproprio.h), linked to the shared library as a user's would be;
# tests/library_test.cpp also builds examples/ as a project of its own against an installed prefix.
add_executable(tp_example_predict examples/predict.c)
target_link_libraries(tp_example_predict PRIVATE thinkproprio_shared)
set_target_properties(tp_example_predict PROPERTIES C_STANDARD 99 C_EXTENSIONS OFF)
add_executable(tp_example_two_threads examples/two_threads.cpp)
target_link_libraries(tp_example_two_threads PRIVATE thinkproprio_shared Threads::Threads)

# The C API soak (make soak, scripts/soak.sh): a C program on the public header only, not a ctest test.
add_executable(tp_soak tests/soak/soak.c)
target_link_libraries(tp_soak PRIVATE thinkproprio_shared m)

# Tests: one GoogleTest executable per tests/*_test.cpp, each test case registered with CTest.
enable_testing()
include(GoogleTest)
file(GLOB TP_TESTS CONFIGURE_DEPENDS tests/*_test.cpp)
foreach(test_src ${TP_TESTS})
  get_filename_component(test_name ${test_src} NAME_WE)
  add_executable(${test_name} ${test_src} tests/test_util.cpp)
  # Eigen: the tests' independent double-precision products (kernels_test: matmul; selector_test: the votes).
  target_link_libraries(${test_name} PRIVATE tp_core GTest::gtest GTest::gtest_main Eigen3::Eigen)
  target_compile_definitions(${test_name} PRIVATE
    TP_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    TP_BINARY_DIR="${CMAKE_BINARY_DIR}" TP_CLI="$<TARGET_FILE:thinkproprio>"
    TP_EXAMPLE_PREDICT="$<TARGET_FILE:tp_example_predict>" TP_CMAKE_COMMAND="${CMAKE_COMMAND}"
    TP_EXAMPLE_TWO_THREADS="$<TARGET_FILE:tp_example_two_threads>"
    TP_SHARED_LIBRARY="$<TARGET_FILE:thinkproprio_shared>" TP_ABI_VERSION=${TP_ABI_VERSION})
  add_dependencies(${test_name} thinkproprio tp_example_predict tp_example_two_threads thinkproprio_shared
                   thinkproprio_static tp_layer_check)
  gtest_discover_tests(${test_name} DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
    PROPERTIES TIMEOUT 900)
endforeach()

# The Python module (python/thinkproprio) over the shared library, against the C example and the CLI. Debian's
# /usr/bin/python3 with python3-numpy (scripts/install-deps.sh); the test binaries above build what it runs.
find_program(TP_PYTHON3 python3 PATHS /usr/bin NO_DEFAULT_PATH)
# Under TP_SANITIZE the instrumented library is loaded into an uninstrumented python3: the ASan runtime must come
# first (LD_PRELOAD), and CPython's own allocations at exit are not ours to leak-check.
set(TP_PYTHON_SANITIZE_ENV "")
if(TP_SANITIZE)
  execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libasan.so OUTPUT_VARIABLE TP_LIBASAN
                  OUTPUT_STRIP_TRAILING_WHITESPACE)
  # libstdc++ preloaded too: python3 does not link it, and ASan's __cxa_throw interceptor must find the real one
  # when it starts (else the first C++ exception aborts with "CHECK failed: ... real___cxa_throw").
  execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libstdc++.so.6 OUTPUT_VARIABLE TP_LIBSTDCXX
                  OUTPUT_STRIP_TRAILING_WHITESPACE)
  set(TP_PYTHON_SANITIZE_ENV "LD_PRELOAD=${TP_LIBASAN}:${TP_LIBSTDCXX};ASAN_OPTIONS=detect_leaks=0;")
endif()
# scripts/bench_compare.py's decisions (skips, export checks, targets, tables) without running an engine.
add_test(NAME bench_compare_logic COMMAND ${TP_PYTHON3} ${CMAKE_SOURCE_DIR}/tests/python/test_bench_compare.py)
set_tests_properties(bench_compare_logic PROPERTIES TIMEOUT 60)
add_test(NAME python_module COMMAND ${TP_PYTHON3} ${CMAKE_SOURCE_DIR}/tests/python/test_thinkproprio.py)
set_tests_properties(python_module PROPERTIES TIMEOUT 900 ENVIRONMENT
  "${TP_PYTHON_SANITIZE_ENV}THINKPROPRIO_LIBRARY=$<TARGET_FILE:thinkproprio_shared>;TP_CLI=$<TARGET_FILE:thinkproprio>;TP_EXAMPLE_PREDICT=$<TARGET_FILE:tp_example_predict>;TP_SOURCE_DIR=${CMAKE_SOURCE_DIR};TP_TMP=${CMAKE_BINARY_DIR}/test-tmp")

# The safety shield's Python side (python/thinkproprio/shield.py) against check-path --json (tests/python/test_shield.py).
add_test(NAME python_shield COMMAND ${TP_PYTHON3} ${CMAKE_SOURCE_DIR}/tests/python/test_shield.py)
set_tests_properties(python_shield PROPERTIES TIMEOUT 300 ENVIRONMENT
  "${TP_PYTHON_SANITIZE_ENV}THINKPROPRIO_LIBRARY=$<TARGET_FILE:thinkproprio_shared>;TP_CLI=$<TARGET_FILE:thinkproprio>;TP_SOURCE_DIR=${CMAKE_SOURCE_DIR};TP_TMP=${CMAKE_BINARY_DIR}/test-tmp")

# `thinkproprio serve` over loopback with an openpi-protocol client (tests/serve/): the protocol and its errors, and
# the behaviour under load. Debian's python3-websockets and python3-msgpack (scripts/install-deps.sh).
foreach(serve_test serve_protocol:test_serve serve_load:test_serve_load)
  string(REPLACE ":" ";" parts ${serve_test})
  list(GET parts 0 name)
  list(GET parts 1 script)
  add_test(NAME ${name} COMMAND ${TP_PYTHON3} ${CMAKE_SOURCE_DIR}/tests/serve/${script}.py)
  set_tests_properties(${name} PROPERTIES TIMEOUT 600 ENVIRONMENT
    "TP_CLI=$<TARGET_FILE:thinkproprio>;TP_SOURCE_DIR=${CMAKE_SOURCE_DIR};TP_TMP=${CMAKE_BINARY_DIR}/test-tmp")
endforeach()

# libFuzzer targets (make fuzz; fuzz/README.md): configured only with -DTP_FUZZ=ON and clang, never part of the
# default build or make test. Each links only the layers its parser needs.
if(TP_FUZZ)
  set(TP_FUZZ_LIBS_gguf tp_runtime)
  set(TP_FUZZ_LIBS_safetensors tp_formats)
  set(TP_FUZZ_LIBS_pytorch tp_formats)
  set(TP_FUZZ_LIBS_tokenizer_json tp_converter)
  set(TP_FUZZ_LIBS_bpe tp_converter)
  set(TP_FUZZ_LIBS_npy tp_formats)
  set(TP_FUZZ_LIBS_args tp_analysis CLI11::CLI11)  # observation_args.cpp also loads images
  set(TP_FUZZ_LIBS_scene tp_shield)
  set(TP_FUZZ_LIBS_episode tp_analysis)
  set(TP_FUZZ_LIBS_results tp_analysis)
  set(TP_FUZZ_LIBS_serve tp_server)
  set(TP_FUZZ_EXTRA_args tools/observation_args.cpp)
  file(GLOB TP_FUZZ_SOURCES CONFIGURE_DEPENDS fuzz/fuzz_*.cpp)
  foreach(src ${TP_FUZZ_SOURCES})
    get_filename_component(name ${src} NAME_WE)
    string(REGEX REPLACE "^fuzz_" "" short ${name})
    add_executable(${name} ${src} ${TP_FUZZ_EXTRA_${short}})
    target_link_libraries(${name} PRIVATE ${TP_FUZZ_LIBS_${short}})
    target_link_options(${name} PRIVATE -fsanitize=fuzzer)
    target_compile_definitions(${name} PRIVATE TP_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  endforeach()
endif()
