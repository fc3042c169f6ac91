#!/usr/bin/env node
// Writes tests/data/tokenizer_golden.json: token ids of the strings in strings.json computed by Hugging Face
// tokenizers (Rust, through its official Node binding) on tests/data/florence2/tokenizer.json plus Florence2Processor's
// 1024 tokens and FLOWER's <Flow>. Tokenizers.js (a separate pure-JS implementation) is run as a cross-check and its
// disagreements are listed in the output (the Rust ids are the golden ones).
//   npm ci --prefix tests/reference/tokenizer && node tests/reference/tokenizer/make_tokenizer_golden.mjs [out.json]
import fs from 'node:fs';
import path from 'node:path';
import crypto from 'node:crypto';
import { fileURLToPath } from 'node:url';
import { loadRust, loadJs, versions, DEFAULT_TOKENIZER_JSON } from './florence_tokenizer.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const outPath = process.argv[2] || path.resolve(here, '../../data/tokenizer_golden.json');
const spec = JSON.parse(fs.readFileSync(path.join(here, 'strings.json'), 'utf8'));
const FLOWER_MAX = 77;
// FLOWER's prompt rule (spec section 2): Python's str.strip() (the str.isspace() code points, not JavaScript's trim
// set), split on "\n", strip each piece, join with " ". The full set of cases for this rule is
// tests/data/prompt_golden.json, made by the Python reference (tests/reference/make_prompt_golden.py).
const PY_SPACE = '[\\t\\n\\v\\f\\r\\x1c-\\x20\\x85\\xa0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]';
const pyStrip = (s) => s.replace(new RegExp(`^${PY_SPACE}+|${PY_SPACE}+$`, 'g'), '');
const flowerPrompt = (ins) => pyStrip(spec.prompt_template.replace('{instruction}', ins)).split('\n').map(pyStrip).join(' ');

const rust = await loadRust(DEFAULT_TOKENIZER_JSON);
let js = null;
try { js = await loadJs(DEFAULT_TOKENIZER_JSON); } catch (e) { console.error(`Tokenizers.js cross-check skipped: ${e.message}`); }

const cases = [];
const add = (text, maxLength, kind) => cases.push({ text, max_length: maxLength, kind });
for (const ins of spec.instructions) {
  add(ins, 0, 'instruction');
  add(flowerPrompt(ins), FLOWER_MAX, 'flower_prompt');
}
for (const s of spec.strings) add(s, 0, 'string');
for (const t of spec.truncate) add(t.text, t.max_length, 'truncate');

const seen = new Set();
const out = [];
const jsMismatch = [];
for (const c of cases) {
  const key = JSON.stringify([c.text, c.max_length]);
  if (seen.has(key)) continue;
  seen.add(key);
  c.ids = await rust.encode(c.text, c.max_length);
  out.push(c);
  if (c.max_length === 0 && c.ids.length > FLOWER_MAX) {  // long strings: also the FLOWER truncation
    const t = { text: c.text, max_length: FLOWER_MAX, kind: 'truncate', ids: await rust.encode(c.text, FLOWER_MAX) };
    const k2 = JSON.stringify([t.text, t.max_length]);
    if (!seen.has(k2)) { seen.add(k2); out.push(t); }
  }
}
if (js) {
  for (let i = 0; i < out.length; i++) {
    const j = await js.encode(out[i].text, out[i].max_length);
    if (JSON.stringify(j) !== JSON.stringify(out[i].ids)) jsMismatch.push({ index: i, text: out[i].text, ids: j });
  }
}

const sha = crypto.createHash('sha256').update(fs.readFileSync(DEFAULT_TOKENIZER_JSON)).digest('hex');
const v = versions();
const header = {
  generator: 'tests/reference/tokenizer/make_tokenizer_golden.mjs (input: strings.json)',
  implementation: `Hugging Face tokenizers ${v.rust} (Rust library, official Node binding "tokenizers")`,
  tokenizer_json: 'tests/data/florence2/tokenizer.json',
  tokenizer_json_sha256: sha,
  added_tokens: "Florence2Processor's 1024 special tokens (50265..51288) then FLOWER's <Flow> (51289), via add_special_tokens",
  post_processing: 'RobertaProcessing <s> ... </s>; max_length > 0 means truncation=True with that max_length (it includes <s> and </s>)',
  crosscheck: js ? `Tokenizers.js ${v.js}: ${jsMismatch.length} of ${out.length} cases differ (listed in crosscheck_mismatches)` : 'not run',
  crosscheck_mismatches: jsMismatch,
};
// One case per line, so a regenerated file diffs readably.
let text = '{\n';
for (const [k, val] of Object.entries(header)) text += `  ${JSON.stringify(k)}: ${JSON.stringify(val)},\n`;
text += '  "cases": [\n';
text += out.map((c) => '    ' + JSON.stringify({ text: c.text, max_length: c.max_length, kind: c.kind, ids: c.ids })).join(',\n');
text += '\n  ]\n}\n';
fs.writeFileSync(outPath, text);
console.log(`wrote ${outPath}: ${out.length} cases; Tokenizers.js cross-check: ${js ? jsMismatch.length + ' mismatches' : 'skipped'}`);
for (const m of jsMismatch) console.log(`  differs: ${JSON.stringify(m.text)} rust=${JSON.stringify(out[m.index].ids)} js=${JSON.stringify(m.ids)}`);
