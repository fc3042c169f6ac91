#!/usr/bin/env bash
# `make demo`: make a small synthetic model, convert it, inspect it and run the policy on the sample images in
# tests/data/demo (rendered tabletop scenes: three blocks and a gripper, static and gripper views).
# Then the trained tiny checkpoint committed in tests/data/trained-tiny.
set -euo pipefail
BUILD=${1:-build}
CLI="$BUILD/bin/thinkproprio"
OUT=demo-out
mkdir -p "$OUT"
TOK=tests/data/florence2/tokenizer.json
PROPRIO="0.02,-0.01,0.05,3.14,0.0,1.57,0.06,0.0,-0.48,0.0,-1.99,-0.02,1.5,0.79,1.0"

echo "== 1. synthesise a tiny ThinkProprio checkpoint (random weights under the real FLOWER key names)"
"$CLI" synth --config tiny --seed 1 --out "$OUT/tiny.safetensors"
echo
echo "== 2. convert it to GGUF (f32 weights, q8_0 word embeddings, precomputed tables)"
"$CLI" convert "$OUT/tiny.safetensors" --out "$OUT/tiny.gguf" --tokenizer "$TOK"
echo
echo "== 3. inspect (first lines)"
"$CLI" inspect "$OUT/tiny.gguf" > "$OUT/tiny.inspect.txt"
head -n 12 "$OUT/tiny.inspect.txt"
echo "   ... (full listing in $OUT/tiny.inspect.txt)"
tail -n 3 "$OUT/tiny.inspect.txt"
echo
echo "== 4. run the policy: two camera images, an instruction, a 15-D robot state"
"$CLI" run "$OUT/tiny.gguf" --static tests/data/demo/static.png --gripper tests/data/demo/gripper.png \
  --instruction "push the red block to the left" --proprio "$PROPRIO" --seed 7 --threads "$(nproc)"

TRAINED=tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt
echo
echo "== 5. the trained tiny checkpoint (torch.save, Lightning layout): its selector keeps about a third of the tokens"
"$CLI" convert "$TRAINED" --out "$OUT/trained-tiny.gguf" --tokenizer "$TOK" --quiet
"$CLI" run "$OUT/trained-tiny.gguf" --static tests/data/demo/static.png --gripper tests/data/demo/gripper.png \
  --instruction "push the red block to the left" --proprio "$PROPRIO" --seed 7 --threads "$(nproc)"
echo
echo "demo files are in $OUT/"
