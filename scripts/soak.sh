#!/bin/bash
# make soak [SOAK_N=N]: the C API soak (tests/soak/soak.c) on the synthetic tiny model at f32: N predicts (default
# 10000) with repeated, fresh and invalid observations; prints the RSS after warm-up and at the end. Not part of
# make test (about 2.5 min on one core here; README, "Reliability").
set -eu
build=${1:-build}
n=${2:-10000}
dir="$build/soak"
mkdir -p "$dir"
root=$(cd "$(dirname "$0")/.." && pwd)
"$build/bin/thinkproprio" synth --config tiny --seed 21 --out "$dir/tiny.safetensors" >/dev/null
"$build/bin/thinkproprio" convert "$dir/tiny.safetensors" --out "$dir/tiny.gguf" --type f32 --embed-type f32 --quiet \
  --tokenizer "$root/tests/data/florence2/tokenizer.json"
start=$(date +%s)
"$build/bin/tp_soak" "$dir/tiny.gguf" "$n" 1
echo "soak: $(( $(date +%s) - start )) s wall"
