#!/bin/bash
# make test-sanitize: the whole suite built with GCC's AddressSanitizer + UndefinedBehaviorSanitizer (LeakSanitizer
# included) in build-sanitize/, then run with ctest. Any sanitizer report fails the test it happens in
# (halt_on_error, -fno-sanitize-recover). Not part of make test or .ci/run: it takes far longer (README,
# "Reliability"). JOBS=N sets the build and ctest parallelism (default 2).
set -u
root=$(cd "$(dirname "$0")/.." && pwd)
build=${SANITIZE_BUILD:-$root/build-sanitize}
jobs=${JOBS:-2}
start=$(date +%s)
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_C_COMPILER_LAUNCHER=ccache -DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=Release -DTP_SANITIZE=ON "${launcher[@]}" ${SANITIZE_CMAKE_FLAGS:-} \
  >/dev/null || exit 2
cmake --build "$build" -j "$jobs" || exit 2
built=$(date +%s)
# (The Python module test preloads the ASan runtime into python3: CMakeLists.txt, TP_PYTHON_SANITIZE_ENV.)
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0:halt_on_error=1:detect_stack_use_after_return=0}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
(cd "$build" && ctest -j "$jobs" --output-on-failure ${CTEST_ARGS:-})
rc=$?
end=$(date +%s)
echo "test-sanitize: build $((built - start)) s, suite $((end - built)) s (JOBS=$jobs)"
exit $rc
