#!/usr/bin/env python3
"""Writes tests/data/prompt_golden.json: FLOWER prompts for instructions as real front ends deliver them (newlines,
"\\r\\n", blank lines, padding, Unicode whitespace), built by the reference's build_prompt (Python's own str.strip /
str.split, spec section 2 "Text prompt"), with their token ids from Hugging Face tokenizers (tokenizer/tokenize.mjs,
truncation at 77 as FLOWER does). Also records the code points for which this Python's str.isspace() is true, so the
C++ whitespace class is pinned against Python itself.

    npm ci --prefix tests/reference/tokenizer     # once
    /usr/bin/python3 tests/reference/make_prompt_golden.py [--out tests/data/prompt_golden.json]
"""
import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
import thinkproprio_ref as R  # noqa: E402

# (name, instruction). Every whitespace class of spec section 2 appears at the ends, around a newline and inside a
# line; a few characters that look like whitespace but are not str.isspace() (U+200B, U+FEFF) show they are kept.
CASES = [
    ("plain", "push the red block to the left"),
    ("newline", "push the red block\nto the left"),
    ("issue_example", "push\tthe\nblock"),
    ("crlf", "push the red block\r\nto the left"),
    ("crlf_trailing", "push the red block to the left\r\n"),
    ("blank_lines", "push the red block\n\n\nto the left"),
    ("blank_lines_crlf", "\r\n\r\npush the red block\r\n\r\n\r\nto the left\r\n\r\n"),
    ("leading_trailing_spaces", "   push the red block to the left   "),
    ("leading_trailing_tabs", "\t\tpush the red block to the left\t"),
    ("spaces_tabs_around_newline", "push the red block \t \n\t  to the left"),
    ("inner_tab_kept", "push\tthe red block"),
    ("inner_double_space_kept", "push  the red block"),
    ("inner_cr_kept", "push\rthe red block"),
    ("nbsp_ends", "\u00a0push the red block to the left\u00a0"),
    ("nbsp_around_newline", "push the red block\u00a0\n\u00a0to the left"),
    ("nbsp_inner_kept", "push the\u00a0red block"),
    ("ideographic_space_ends", "\u3000push the red block\u3000"),
    ("em_en_thin_spaces", "\u2003\u2002push the red block\u2009\n\u200ato the left\u2000"),
    ("narrow_nbsp_math_space", "\u202fpush the red block\u205f\n\u202fto the left\u205f"),
    ("ogham_space", "\u1680push the red block\u1680"),
    ("line_paragraph_separator", "\u2028push the red block\u2029\nto the left\u2028"),
    ("line_separator_inner_kept", "push the red block\u2028to the left"),
    ("next_line_u0085", "\u0085push the red block\u0085\n\u0085to the left\u0085"),
    ("vt_ff", "\x0b\x0cpush the red block\x0c\n\x0bto the left\x0b"),
    ("info_separators_1c_1f", "\x1c\x1dpush the red block\x1e\n\x1fto the left\x1c"),
    ("zero_width_space_kept", "\u200bpush the red block\u200b"),
    ("bom_kept", "\ufeffpush the red block\ufeff"),
    ("mixed", "  \u00a0push the red block \u3000\r\n\r\n\t\u2003to the left\u00a0 \n "),
    ("empty", ""),
    ("whitespace_only", " \t\r\n\u00a0\u3000\u2003\n\u0085\x1c "),
    ("newline_only", "\n"),
    ("crlf_only", "\r\n"),
    ("long_multiline_truncated",
     "pick up the small red block that is lying on the left side of the table\n\n"
     "then lift it carefully above the blue block and move it slowly to the right\r\n"
     "  and finally place it down gently on top of the pink block near the drawer handle,\n"
     "\tthen release it and move the gripper back to where it started  \n"),
]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(ROOT, "tests", "data", "prompt_golden.json"))
    a = ap.parse_args()

    prompts = [R.build_prompt(ins) for _, ins in CASES]
    ids = R.tokenize(prompts, repo_root=ROOT, max_length=77)
    by_name = {n: i for (n, _), i in zip(CASES, ids)}
    # The spec's own statements, checked here so the file cannot record something else.
    assert by_name["whitespace_only"] == by_name["empty"] == by_name["newline_only"] == by_name["crlf_only"]
    assert prompts[1] == R.build_prompt("push the red block to the left")
    assert len(by_name["long_multiline_truncated"]) == 77

    with open(os.path.join(HERE, "tokenizer", "package.json")) as f:
        tok_version = json.load(f)["dependencies"]["tokenizers"]
    header = {
        "generator": "tests/reference/make_prompt_golden.py (prompts: thinkproprio_ref.build_prompt; "
                     "ids: tests/reference/tokenizer/tokenize.mjs --max-length 77)",
        "python": sys.version.split()[0],
        "tokenizer": "Hugging Face tokenizers %s (Rust, Node binding) on tests/data/florence2/tokenizer.json "
                     "plus Florence's 1024 tokens and <Flow>" % tok_version,
        "rule": "spec section 2: prompt = template.replace('{instruction}', instruction).strip(); "
                "prompt = ' '.join(line.strip() for line in prompt.split('\\n'))",
        "prompt_template": R.PROMPT_TEMPLATE,
        "python_whitespace": [c for c in range(0x110000) if chr(c).isspace()],
    }
    text = "{\n"
    for k, v in header.items():
        text += "  %s: %s,\n" % (json.dumps(k), json.dumps(v))
    text += '  "cases": [\n'
    text += ",\n".join("    " + json.dumps({"name": n, "instruction": ins, "prompt": p, "ids": i})
                       for (n, ins), p, i in zip(CASES, prompts, ids))
    text += "\n  ]\n}\n"
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, a.out)
    print("wrote %s: %d cases" % (os.path.relpath(a.out, ROOT), len(CASES)))


if __name__ == "__main__":
    main()
