// ONNX Runtime peer of `make bench-compare`: times the ONNX export of the PyTorch reference's stages
// (tests/reference/export_onnx.py) with onnxruntime-node (pinned in package-lock.json; installed with
// `npm ci --ignore-scripts`, whose skipped install script would only fetch optional GPU binaries).
//
//   node ort_bench.mjs --dir ONNX_DIR --threads 2 --steps 5 --warmup 1
//
// One step: vision.onnx on both views, encoder.onnx on the sequence the PyTorch float32 selector built for the same
// inputs (the selector is not exported), then the action head: context.onnx on the encoder's output and, from the
// same initial noise, one velocity.onnx run per Euler step (z <- z - v / steps here, then the clamp). Sessions:
// intraOpNumThreads = --threads, one inter-op thread, sequential execution, spinning off, all graph optimisations.
// Prints one JSON object: per-stage times of every step (ms), medians, the largest differences of its visual tokens,
// encoder features and actions from PyTorch float32's for the same inputs (exported beside the graphs), and the
// process's peak RSS.
import fs from 'node:fs';
import path from 'node:path';
import process from 'node:process';
import * as ort from 'onnxruntime-node';

function arg(name, def) {
  const i = process.argv.indexOf(name);
  return i >= 0 && i + 1 < process.argv.length ? process.argv[i + 1] : def;
}

const dir = arg('--dir');
const threads = parseInt(arg('--threads', '2'), 10);
const steps = parseInt(arg('--steps', '5'), 10);
const warmup = parseInt(arg('--warmup', '1'), 10);
if (!dir || !(threads >= 1) || !(steps >= 1) || !(warmup >= 0)) {
  console.error('usage: node ort_bench.mjs --dir ONNX_DIR [--threads N] [--steps N] [--warmup N]');
  process.exit(2);
}
const manifest = JSON.parse(fs.readFileSync(path.join(dir, 'manifest.json'), 'utf8'));

function input(name) {
  const m = manifest.inputs[name];
  const buf = fs.readFileSync(path.join(dir, m.file));
  const n = m.shape.reduce((a, b) => a * b, 1);
  if (buf.length !== 4 * n) throw new Error(`${m.file}: ${buf.length} bytes, expected ${4 * n} for shape ${m.shape}`);
  const data = new Float32Array(n);
  for (let i = 0; i < n; ++i) data[i] = buf.readFloatLE(4 * i);
  return new ort.Tensor('float32', data, m.shape);
}

const options = {
  intraOpNumThreads: threads,
  interOpNumThreads: 1,
  executionMode: 'sequential',
  graphOptimizationLevel: 'all',
  extra: { session: { intra_op: { allow_spinning: '0' }, inter_op: { allow_spinning: '0' } } },
};

const t0 = performance.now();
const vision = await ort.InferenceSession.create(path.join(dir, manifest.graphs.vision), options);
const encoder = await ort.InferenceSession.create(path.join(dir, manifest.graphs.encoder), options);
const context = await ort.InferenceSession.create(path.join(dir, manifest.graphs.context), options);
const velocity = await ort.InferenceSession.create(path.join(dir, manifest.graphs.velocity), options);
const loadMs = performance.now() - t0;

const pixelStatic = input('pixel_static');
const pixelGripper = input('pixel_gripper');
const sequence = input('encoder_input');
const noise = input('noise');
const steps_euler = manifest.euler_steps;
const conds = [];
for (let k = 0; k < steps_euler; ++k) conds.push(input(`cond_step${k}`));

async function actionHead(features) {
  const ctx = (await context.run({ features })).context;
  let z = new Float32Array(noise.data);
  for (let k = 0; k < steps_euler; ++k) {
    const v = (await velocity.run({ z: new ort.Tensor('float32', z, noise.dims), cond: conds[k], context: ctx })).velocity.data;
    const next = new Float32Array(z.length);
    for (let i = 0; i < z.length; ++i) next[i] = z[i] - (1 / steps_euler) * v[i];
    z = next;
  }
  for (let i = 0; i < z.length; ++i) z[i] = Math.min(1, Math.max(-1, z[i]));
  return z;
}

const runs = [];
let actions = null, tokensStatic = null, tokensGripper = null, features = null;
for (let k = 0; k < warmup + steps; ++k) {
  const a = performance.now();
  tokensStatic = (await vision.run({ pixel: pixelStatic })).tokens;
  tokensGripper = (await vision.run({ pixel: pixelGripper })).tokens;
  const b = performance.now();
  features = (await encoder.run({ sequence })).features;
  const c = performance.now();
  actions = await actionHead(features);
  const d = performance.now();
  if (k >= warmup) runs.push({ vision: b - a, encoder: c - b, action: d - c, total: d - a });
}

const median = (xs) => {
  const s = [...xs].sort((x, y) => x - y);
  const n = s.length;
  return n % 2 ? s[(n - 1) / 2] : 0.5 * (s[n / 2 - 1] + s[n / 2]);
};
const medians = {};
for (const key of ['vision', 'encoder', 'action', 'total']) medians[key] = median(runs.map((r) => r[key]));

// Largest |ours - reference| and the reference's largest |value| (the scale the difference is judged against).
function diff(ours, ref) {
  if (ours.length !== ref.length) throw new Error(`output has ${ours.length} values, the reference ${ref.length}`);
  let d = 0, scale = 0;
  for (let i = 0; i < ref.length; ++i) {
    d = Math.max(d, Math.abs(ours[i] - ref[i]));
    scale = Math.max(scale, Math.abs(ref[i]));
  }
  return { max_abs_diff: d, ref_max_abs: scale };
}
const tokens = new Float32Array(tokensStatic.data.length + tokensGripper.data.length);
tokens.set(tokensStatic.data, 0);
tokens.set(tokensGripper.data, tokensStatic.data.length);
const checks = {
  visual_tokens: diff(tokens, input('ref_visual_tokens').data),
  encoder_output: diff(features.data, input('ref_encoder_output').data),
  actions: diff(actions, Float32Array.from(manifest.torch_f32_actions.flat())),
};

console.log(JSON.stringify({
  onnxruntime: ort.env.versions ? ort.env.versions.common : 'unknown',
  threads, steps, warmup, load_ms: loadMs, runs, median_ms: medians,
  n_encoder_tokens: manifest.n_encoder_tokens, kept: manifest.kept ? manifest.kept.length : null,
  max_abs_diff_vs_torch_f32: checks.actions.max_abs_diff,
  checks_vs_torch_f32: checks,
  peak_rss_mib: process.resourceUsage().maxRSS / 1024,
}));
