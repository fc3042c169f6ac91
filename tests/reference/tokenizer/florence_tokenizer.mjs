// Loads the Florence-2 tokenizer.json the way FLOWER ends up with it, in two independent implementations:
//  - rust: Hugging Face `tokenizers` (the Rust library itself, through its official Node binding). The 1024 tokens of
//    Florence2Processor and FLOWER's <Flow> are added with add_special_tokens, exactly as transformers does for a fast
//    tokenizer (AddedToken(special=True, normalized=False, lstrip=False, rstrip=False, single_word=False)).
//  - js: Tokenizers.js (@huggingface/tokenizers, a pure-JS port), with the same tokens appended to added_tokens.
// Both return encode(text, maxLength) -> ids with <s> ... </s>; maxLength > 0 truncates like truncation=True.
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
export const DEFAULT_TOKENIZER_JSON = path.resolve(here, '../../data/florence2/tokenizer.json');

// Florence2Processor (processing_florence2.py) order, ids 50265..51288; then FLOWER's <Flow> = 51289.
export function florenceAddedTokens() {
  const t = ['<od>', '</od>', '<ocr>', '</ocr>'];
  for (let i = 0; i < 1000; i++) t.push(`<loc_${i}>`);
  t.push('<cap>', '</cap>', '<ncap>', '</ncap>', '<dcap>', '</dcap>', '<grounding>', '</grounding>', '<seg>', '</seg>',
    '<sep>', '<region_cap>', '</region_cap>', '<region_to_desciption>', '</region_to_desciption>', '<proposal>',
    '</proposal>', '<poly>', '</poly>', '<and>');
  return t;
}
export const FLOW_TOKEN = '<Flow>';

export function versions() {
  const v = (dir) => { try { return JSON.parse(fs.readFileSync(path.join(here, 'node_modules', dir, 'package.json'))).version; } catch { return '?'; } };
  return { rust: v('tokenizers'), js: v('@huggingface/tokenizers') };
}

export async function loadRust(tokenizerJson = DEFAULT_TOKENIZER_JSON, { withFlow = true } = {}) {
  const tk = (await import('tokenizers')).default;
  const tok = tk.Tokenizer.fromFile(tokenizerJson);
  tok.addSpecialTokens(florenceAddedTokens());
  if (withFlow) tok.addSpecialTokens([FLOW_TOKEN]);
  const expected = withFlow ? 51290 : 51289;
  if (tok.getVocabSize(true) !== expected || tok.tokenToId('<od>') !== 50265 || tok.tokenToId('<and>') !== 51288 ||
      (withFlow && tok.tokenToId(FLOW_TOKEN) !== 51289)) {
    throw new Error(`${tokenizerJson}: unexpected vocabulary after adding Florence's tokens (size ${tok.getVocabSize(true)})`);
  }
  return {
    name: 'tokenizers (Rust)',
    async encode(text, maxLength = 0) {
      if (maxLength > 0) tok.setTruncation(maxLength); else tok.disableTruncation();
      const e = await tok.encode(text);
      return e.getIds();
    },
    async tokens(text) { return (await tok.encode(text)).getTokens(); },
  };
}

export async function loadJs(tokenizerJson = DEFAULT_TOKENIZER_JSON, { withFlow = true } = {}) {
  const { Tokenizer } = await import('@huggingface/tokenizers');
  const json = JSON.parse(fs.readFileSync(tokenizerJson, 'utf8'));
  const add = florenceAddedTokens();
  if (withFlow) add.push(FLOW_TOKEN);
  let id = Object.keys(json.model.vocab).length;
  for (const content of add) {
    json.added_tokens.push({ id: id++, content, single_word: false, lstrip: false, rstrip: false, normalized: false, special: true });
  }
  const tok = new Tokenizer(json, {});
  return {
    name: 'Tokenizers.js',
    async encode(text, maxLength = 0) {
      const ids = Array.from(tok.encode(text).ids, Number);
      if (maxLength > 0 && ids.length > maxLength) return [...ids.slice(0, maxLength - 1), ids[ids.length - 1]];
      return ids;
    },
  };
}
