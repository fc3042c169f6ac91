#!/bin/bash
# make fuzz [FUZZ_SECONDS=N] [FUZZ_TARGETS="gguf npy ..."]: builds the libFuzzer targets (clang, ASan + UBSan) in
# build-fuzz/ and runs each for N seconds (default 60) on one core, one after another, starting from the committed
# seeds in fuzz/corpus/<target> (read only; new inputs go to build-fuzz/corpus/<target>). Prints executions per
# second and the coverage (libFuzzer's "cov": edges reached) per target; a crash, leak, timeout or sanitizer report
# fails the run and leaves the input in build-fuzz/artifacts/. See fuzz/README.md.
set -u
root=$(cd "$(dirname "$0")/.." && pwd)
build=${FUZZ_BUILD:-$root/build-fuzz}
seconds=${FUZZ_SECONDS:-60}
targets=${FUZZ_TARGETS:-"gguf safetensors pytorch tokenizer_json bpe npy args scene episode results serve"}
jobs=${JOBS:-2}
if ! command -v clang++ >/dev/null; then
  echo "fuzz: clang++ not found; install Debian's clang (apt-get install clang, which brings libFuzzer)" >&2; exit 2
fi
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_C_COMPILER_LAUNCHER=ccache -DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DTP_FUZZ=ON -DCMAKE_C_COMPILER=clang \
  -DCMAKE_CXX_COMPILER=clang++ "${launcher[@]}" ${FUZZ_CMAKE_FLAGS:-} >/dev/null || exit 2
names=()
for t in $targets; do names+=("fuzz_$t"); done
cmake --build "$build" -j "$jobs" --target "${names[@]}" || exit 2
mkdir -p "$build/artifacts"
# the file-based targets write each input to $TMPDIR: a tmpfs when there is one
[ -z "${TMPDIR:-}" ] && [ -d /dev/shm ] && [ -w /dev/shm ] && TMPDIR=/dev/shm
export TMPDIR=${TMPDIR:-/tmp}
failed=0
summary=()
for t in $targets; do
  mkdir -p "$build/corpus/$t"
  log="$build/fuzz_$t.log"
  echo "fuzz: $t for ${seconds} s (log $log)"
  # -rss_limit_mb: a GGUF / checkpoint reader must not allocate what the input merely claims
  ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1} UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1} \
    "$build/bin/fuzz_$t" -max_total_time="$seconds" -print_final_stats=1 -timeout=10 -rss_limit_mb=2048 \
      -max_len=65536 -artifact_prefix="$build/artifacts/$t-" "$build/corpus/$t" "$root/fuzz/corpus/$t" \
      > "$log" 2>&1
  rc=$?
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
  ft=$(grep -o 'ft: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
  corp=$(grep -o 'corp: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
  status=ok
  if [ $rc -ne 0 ]; then status="FAILED (rc $rc; see $log)"; failed=1; grep -m3 -E 'ERROR|SUMMARY|runtime error' "$log"; fi
  summary+=("$(printf '%-15s %9s execs %7s exec/s  cov %6s  ft %6s  corpus %5s  %s' "$t" "${execs:-?}" "${rate:-?}" \
    "${cov:-?}" "${ft:-?}" "${corp:-?}" "$status")")
done
echo "fuzz: ${seconds} s per target"
printf '%s\n' "${summary[@]}"
exit $failed
