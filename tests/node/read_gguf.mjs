// Independent GGUF reader check (used by tests/gguf_node_test.cpp): opens a local GGUF file with the npm package
// @huggingface/gguf and prints what that library sees as one JSON object:
//   {"library", "version", "tensor_count", "kv_count", "little_endian", "tensor_data_offset", "parameter_count",
//    "metadata": [{"key", "type", "sub_type", "value"}, ...] (in the library's key order),
//    "tensors": [{"name", "n_dims", "shape", "dtype", "offset"}, ...]}
// JSON cannot carry every value exactly, so: BigInt (uint64 / int64 values, dims, offsets) -> {"bigint": "123"},
// non-finite numbers and -0 -> {"float": "nan" | "inf" | "-inf" | "-0"}.
// Usage: node read_gguf.mjs FILE.gguf
import { readFileSync } from "node:fs";
import { gguf } from "@huggingface/gguf";

const file = process.argv[2];
if (!file) {
  console.error("usage: node read_gguf.mjs FILE.gguf");
  process.exit(2);
}

function encode(v) {
  if (typeof v === "bigint") return { bigint: v.toString() };
  if (typeof v === "number") {
    if (Number.isNaN(v)) return { float: "nan" };
    if (v === Infinity) return { float: "inf" };
    if (v === -Infinity) return { float: "-inf" };
    if (Object.is(v, -0)) return { float: "-0" };
    return v;
  }
  if (Array.isArray(v)) return v.map(encode);
  return v;
}

// The package does not export its package.json; read it from the node_modules beside this script.
let library = "@huggingface/gguf@unknown";
try {
  const pkg = JSON.parse(readFileSync(new URL("./node_modules/@huggingface/gguf/package.json", import.meta.url)));
  library = `${pkg.name}@${pkg.version}`;
} catch {}

try {
  const r = await gguf(file, { allowLocalFile: true, typedMetadata: true, computeParametersCount: true });
  const out = {
    library,
    version: r.metadata.version,
    tensor_count: encode(r.metadata.tensor_count),
    kv_count: encode(r.metadata.kv_count),
    little_endian: r.littleEndian,
    tensor_data_offset: encode(r.tensorDataOffset),
    parameter_count: r.parameterCount,
    metadata: Object.entries(r.typedMetadata).map(([key, e]) => ({
      key,
      type: e.type,
      sub_type: e.subType ?? null,
      value: encode(e.value),
    })),
    tensors: r.tensorInfos.map((t) => ({
      name: t.name,
      n_dims: t.n_dims,
      shape: t.shape.map(encode),
      dtype: t.dtype,
      offset: encode(t.offset),
    })),
  };
  process.stdout.write(JSON.stringify(out) + "\n");
} catch (e) {
  console.error(`read_gguf.mjs: ${file}: ${e && e.message ? e.message : e}`);
  process.exit(1);
}
