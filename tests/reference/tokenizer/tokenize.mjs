#!/usr/bin/env node
// Reads a JSON array of strings on stdin and prints a JSON array of id arrays (<s> ... </s> included), computed by
// Hugging Face tokenizers (Rust) with Florence-2's 1024 added tokens and FLOWER's <Flow> (ids 50265..51289).
//   node tests/reference/tokenizer/tokenize.mjs [--max-length N] [--tokenizer PATH] [--impl rust|js] < strings.json
// --max-length N: truncation=True, max_length=N (FLOWER uses 77); default: no truncation.
import fs from 'node:fs';
import { loadRust, loadJs, DEFAULT_TOKENIZER_JSON } from './florence_tokenizer.mjs';

function parseArgs(argv) {
  const o = { maxLength: 0, tokenizer: DEFAULT_TOKENIZER_JSON, impl: 'rust' };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    const next = () => { if (i + 1 >= argv.length) throw new Error(`${a} needs a value`); return argv[++i]; };
    if (a === '--max-length') o.maxLength = parseInt(next(), 10);
    else if (a === '--tokenizer') o.tokenizer = next();
    else if (a === '--impl') o.impl = next();
    else if (a === '-h' || a === '--help') {
      console.log('usage: node tokenize.mjs [--max-length N] [--tokenizer tokenizer.json] [--impl rust|js] < strings.json');
      process.exit(0);
    } else throw new Error(`unknown argument ${a}`);
  }
  if (!Number.isInteger(o.maxLength) || o.maxLength < 0) throw new Error('--max-length must be a non-negative integer');
  return o;
}

try {
  const opts = parseArgs(process.argv.slice(2));
  if (!fs.existsSync(opts.tokenizer)) throw new Error(`tokenizer.json not found: ${opts.tokenizer}`);
  const input = JSON.parse(fs.readFileSync(0, 'utf8'));
  if (!Array.isArray(input) || !input.every((s) => typeof s === 'string')) throw new Error('stdin must be a JSON array of strings');
  const tok = opts.impl === 'js' ? await loadJs(opts.tokenizer) : await loadRust(opts.tokenizer);
  const out = [];
  for (const s of input) out.push(await tok.encode(s, opts.maxLength));
  process.stdout.write(JSON.stringify(out) + '\n');
} catch (e) {
  process.stderr.write(`tokenize.mjs: ${e.message}\n`);
  process.exit(1);
}
