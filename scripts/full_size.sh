#!/usr/bin/env bash
# `make full-size`: the full-size (~0.95 B parameter) checks that are too slow for `make test`:
# synth the full checkpoint, convert it (f32 and q8_0), inspect it and run one step with each, reporting wall time
# and peak RSS (GNU time). Needs ~12 GB of free disk in $OUT (default build/full-size) and ~6 GB of RAM.
set -euo pipefail
BUILD=${1:-build}
CLI="$(cd "$BUILD" && pwd)/bin/thinkproprio"
OUT=${FULL_SIZE_OUT:-$BUILD/full-size}
THREADS=${THREADS:-$(nproc)}
mkdir -p "$OUT"
TOK=tests/data/florence2/tokenizer.json
PROPRIO="0.02,-0.01,0.05,3.14,0.0,1.57,0.06,0.0,-0.48,0.0,-1.99,-0.02,1.5,0.79,1.0"
timed() {  # timed LABEL CMD...: runs CMD, prints its last line and "LABEL: wall S s, peak RSS M MiB"
  local label=$1; shift
  /usr/bin/time -f "%e %M" -o "$OUT/.time" "$@" > "$OUT/.log" 2>&1 || { cat "$OUT/.log"; exit 1; }
  tail -n 1 "$OUT/.log"
  read -r wall rss < "$OUT/.time"
  printf '%s: wall %s s, peak RSS %d MiB\n' "$label" "$wall" $((rss / 1024))
}
[ -x /usr/bin/time ] || { echo "full-size: needs GNU time (apt-get install time)"; exit 1; }
echo "== CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores, threads $THREADS"
[ -f "$OUT/full.safetensors" ] || timed "synth full" "$CLI" synth --config full --seed 1 --out "$OUT/full.safetensors"
timed "convert f32" "$CLI" convert "$OUT/full.safetensors" --out "$OUT/full-f32.gguf" --type f32 --embed-type f32 --tokenizer "$TOK"
timed "convert q8_0" "$CLI" convert "$OUT/full.safetensors" --out "$OUT/full-q8_0.gguf" --type q8_0 --tokenizer "$TOK"
"$CLI" inspect "$OUT/full-q8_0.gguf" --no-tensors | tail -n 1
for m in f32 q8_0; do
  timed "run $m" "$CLI" run "$OUT/full-$m.gguf" --static tests/data/demo/static.png --gripper tests/data/demo/gripper.png \
    --instruction "push the red block to the left" --proprio "$PROPRIO" --seed 7 --threads "$THREADS"
done
