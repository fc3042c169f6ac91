# /usr/bin/python3 fuzz/make_text_seeds.py: writes the seeds of the episode, results and serve targets into
# fuzz/corpus/{episode,results,serve}/ (run once; the outputs are committed). serve needs python3-msgpack.
import json, os, struct, sys
import msgpack

root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus")

def put(target, name, data):
    d = os.path.join(root, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())

# episode: proprio.txt \0 instruction.txt \0 static names \0 gripper names (fuzz/fuzz_episode.cpp)
def episode(proprio, instruction, static, gripper):
    return "\0".join([proprio, instruction, "\n".join(static), "\n".join(gripper)])
toy = open(os.path.join(root, "..", "..", "tests", "data", "episodes", "toy-5001", "proprio.txt")).read()
toy_lines = toy.splitlines()[:3]
put("episode", "toy3", episode("\n".join(toy_lines) + "\n", "push the block\n",
                               ["%06d.png" % i for i in range(3)], ["%06d.png" % i for i in range(3)]))
put("episode", "per_step_crlf", episode("0.5, -1,+2\r\n3e-2,4,5\r\n", "a\r\nb\r\n", ["0.png", "1.jpg"],
                                        ["000000.jpeg", "1.PNG", ".hidden"]))
put("episode", "bad_frames", episode("1\n2\n", "x", ["0.png", "0.jpg", "3.png", "sub/"], ["0.png", "notes.txt"]))
put("episode", "bad_values", episode("1,nan\n1,,2\ninf\n", "", [], []))

# results: replay's JSON Lines (analysis/results.h); N_v = 2 (1 + 2 x 2) = 10
def line(step, n_steps=2, **over):
    j = {"episode": "toy-5001", "step": step, "n_steps": n_steps, "seed": step, "instruction": "push the block",
         "model": "tiny.gguf", "image_size": 64, "n_visual_tokens": 10,
         "actions": [[0.1, -0.2]], "actions_preclamp": [[0.1, -0.2]],
         "kept": {"lang": [0, 3], "prop": [3, 9], "union": [0, 3, 9]}, "token_ids": [0, 2], "proprio_ids": [5],
         "n_encoder_tokens": 12, "sampler": "euler:4", "nfe": 4,
         "sampler_stats": {"nfe": 4, "steps": 4, "failed_steps": 0, "jacobian_evals": 0, "solver_nfe": 0},
         "timings_ms": {"total": 1.5}}
    j.update(over)
    return json.dumps(j) + "\n"
put("results", "two_steps", line(0) + line(1))
put("results", "partial_last", line(1) + line(0)[:-40])
put("results", "crlf_old_no_sampler", (line(0, n_steps=1).replace("\"sampler\": \"euler:4\", ", ""))[:-1] + "\r\n")
put("results", "bad_union", line(0, kept={"lang": [1], "prop": [2], "union": [1]}) +
    line(5) + line(1, n_visual_tokens=11))

# serve: one request message as openpi's client packs it (bin keys in the arrays; server/protocol.h)
def arr(dtype, shape, data):
    return {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": list(shape)}
def request(**over):
    r = {"observation/image": arr("|u1", (4, 4, 3), bytes(range(48))),
         "observation/wrist_image": arr("|u1", (3, 2, 2), bytes(range(12))),
         "observation/state": arr("<f4", (8,), struct.pack("<8f", *[0.125 * i for i in range(8)])),
         "prompt": "push the block"}
    r.update(over)
    return msgpack.packb(r, use_bin_type=True)
put("serve", "libero", request())
put("serve", "noise_seed", request(noise=arr("<f4", (10, 7), struct.pack("<70f", *[0.01 * i for i in range(70)])),
                                   seed={"__npgeneric__": True, "data": 7, "dtype": "<i8"}))
put("serve", "nested_f64_state", msgpack.packb({"observation": {
    "image": arr("|u1", (2, 2, 3), bytes(12)), "wrist_image": arr("|u1", (2, 2, 3), bytes(12)),
    "state": {"__ndarray__": True, "data": struct.pack("<8d", *range(8)), "dtype": "<f8", "shape": [8]}},
    "prompt": b"bytes prompt", "noise": None}, use_bin_type=True))
put("serve", "bad_dtype_shape", request(**{"observation/state": arr(">f4", (2, 4), bytes(32)),
                                           "observation/image": arr("|u1", (4, 5, 3), bytes(60))}))
