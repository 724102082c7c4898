"""Scene files that are wrong in their values or their text: random edits of the rich scene,
extreme numbers, hostile structure (nesting, sizes, encodings, YAML features) and several
mistakes in one file. Each must be refused in one line, or run, or blow up in one line.
"""
from __future__ import annotations

import copy

from .common import BASE_TEXT, pick
from .scene_docs import EXTREMES, base_doc, mutate, numeric_paths, put, rich_doc, scene_case


def gen_mutation(rng, k):
    """1 to 4 random edits of the rich scene: deletions, type swaps, extreme numbers, control
    characters, unknown keys, long lists, deep nesting."""
    doc = rich_doc()
    done = mutate(doc, rng, rng.randint(1, 4))
    return scene_case("mutation", "; ".join(done)[:200], "clean3", doc)


def gen_extreme_number(rng, k):
    """One number of the rich scene set to an extreme (0, -0, 1e-300, 1e300, nan, inf, 2^63, ...)."""
    doc = rich_doc()
    path = rng.choice(numeric_paths(doc))
    value = rng.choice(EXTREMES)
    put(doc, path, value)
    return scene_case("extreme_number", f"{'.'.join(map(str, path))}={value!r}", "clean3", doc)


def _alias_bomb():
    return "mystery:\n  a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"  {chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 10)}]\n" for i in range(9))


STRUCTURE = [
    ("deep_list", "refuse", lambda: BASE_TEXT + "deep: " + "[" * 20000 + "]" * 20000 + "\n"),
    ("deep_map", "refuse", lambda: BASE_TEXT + "deep: " + "{a: " * 400 + "1" + "}" * 400 + "\n"),
    ("deep_block_map", "refuse", lambda: BASE_TEXT + "deep:\n" + "".join(" " * i + "a:\n" for i in range(1, 300))
     + " " * 300 + "b: 1\n"),
    ("many_blocks", "refuse", lambda: BASE_TEXT.replace("blocks: [", "blocks: [" + "{lower: [0, 0, 0], upper: [0.1, 0.1, 0.1]}, " * 30000)),
    ("long_vector", "refuse", lambda: BASE_TEXT.replace("upper: [0.5, 0.5, 0.5]", "upper: [" + ", ".join(["0.5"] * 60000) + "]")),
    ("long_name", "refuse", lambda: BASE_TEXT.replace("name: tiny", "name: " + "n" * 500000)),
    ("long_key", "refuse", lambda: BASE_TEXT + "k" * 300000 + ": 1\n"),
    ("raw_control_char", "refuse", lambda: BASE_TEXT + "seed: 0\x01\n"),
    ("control_char_in_comment", "clean", lambda: BASE_TEXT + "# \x1b[2J cleared\n"),
    ("nul_byte", "refuse", lambda: BASE_TEXT.replace("name: tiny", "name: ti\x00ny")),
    ("escaped_control", "refuse", lambda: BASE_TEXT.replace("name: tiny", 'name: "ti\\x07ny"')),
    ("escaped_surrogate", "refuse", lambda: BASE_TEXT + 'output: {dir: "\\ud800"}\n'),
    ("not_utf8", "refuse", lambda: BASE_TEXT.encode() + b"# caf\xe9\xff\xfe\n"),
    ("utf16", "clean", lambda: BASE_TEXT.encode("utf-16")),
    ("bom", "clean", lambda: "\ufeff" + BASE_TEXT),
    ("empty_file", "refuse", lambda: ""),
    ("only_comment", "refuse", lambda: "# nothing here\n"),
    ("null_document", "refuse", lambda: "~\n"),
    ("top_level_list", "refuse", lambda: "- name: tiny\n- domain: {upper: [1, 1, 1]}\n"),
    ("top_level_scalar", "refuse", lambda: "42\n"),
    ("two_documents", "refuse", lambda: BASE_TEXT + "---\n" + BASE_TEXT),
    ("tab_indent", "refuse", lambda: BASE_TEXT + "extra:\n\tkey: 1\n"),
    ("unclosed_bracket", "refuse", lambda: BASE_TEXT.replace("[0.5, 0.5, 0.5]", "[0.5, 0.5, 0.5")),
    ("duplicate_key", "clean", lambda: BASE_TEXT + "seed: 1\nseed: 2\n"),
    ("alias_bomb", "refuse", lambda: BASE_TEXT + _alias_bomb()),
    ("recursive_alias", "refuse", lambda: BASE_TEXT + "loop: &l [*l]\n"),
    ("merge_key", "clean", lambda: BASE_TEXT.replace("domain: {upper", "base: &b {resolution: 8}\ndomain: {<<: *b, upper")),
    ("huge_int_text", "refuse", lambda: BASE_TEXT + "seed: " + "9" * 5000 + "\n"),
    ("huge_int", "refuse", lambda: BASE_TEXT + "seed: " + "9" * 300 + "\n"),
    ("python_tag", "refuse", lambda: BASE_TEXT.replace("name: tiny", "name: !!python/object/apply:os.system [echo pwned]")),
    ("binary_tag", "refuse", lambda: BASE_TEXT + "seed: !!binary aGVsbG8=\n"),
    ("timestamp", "refuse", lambda: BASE_TEXT + "seed: 2001-12-14\n"),
    ("oversized_file", "refuse", lambda: BASE_TEXT + "#" * (3 * 2**20) + "\n"),
    ("unknown_top_key", "refuse", lambda: BASE_TEXT + "colour: blue\n"),
    ("unknown_nested_key", "refuse", lambda: BASE_TEXT.replace("resolution: 8}", "resolution: 8, lowr: [0, 0, 0]}")),
    ("key_control_char", "refuse", lambda: BASE_TEXT + "se\x02ed: 1\n"),
    ("non_string_key", "refuse", lambda: BASE_TEXT + "[1, 2]: 3\n"),
    ("crlf", "run", lambda: BASE_TEXT.replace("\n", "\r\n")),
    ("random_bytes", "refuse", None),
]


def gen_structure(rng, k):
    """Scene files hostile in their structure: nesting, sizes, encodings, YAML features."""
    variant, expect, make = pick(rng, STRUCTURE, k, "structure")
    if make is None:
        data = rng.randbytes(rng.choice([16, 4096]))
    else:
        data = make()
    return scene_case("structure", variant, expect, data)


PROBLEMS = [
    ("time.frames", -3), ("domain.resolution", 2), ("screen.resolution", [1, 1]), ("fluid.particles_per_cell", 0),
    ("camera.fov_deg", 200), ("foam.rate", -1), ("pressure.tolerance", 2), ("fluid.flip_ratio", 1.5), ("seed", -1),
    ("colour", "blue"), ("time.cfl", 0), ("screen.spacing", 0), ("foam.lifetime", [3, 1]), ("denoiser.kind", "magic"),
    ("output.usd", "yes"), ("camera.near", 0), ("domain.upper", [0.5, 0.5]), ("fluid.gravity", [0, float("nan"), 0]),
    ("solids", [{"shape": "box", "center": [0.25, 0.35, 0.25], "size": [0, 0, 0]}]),
    ("solids", [{"shape": "cylinder", "center": [0.25, 0.35, 0.25], "radius": 0.05, "height": 0, "axis": [0, 0, 0]}]),
    ("emitters", [{"shape": "sphere", "center": [9, 9, 9], "radius": -1, "rate": 1e300}]),
    ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [-1, -1, -1]}, {"shape": "sphere", "radius": 0}]),
]


def gen_multi_problem(rng, k):
    """Several independent mistakes in one file: still one line."""
    chosen = rng.sample(range(len(PROBLEMS)), rng.randint(2, 5))
    doc = base_doc()
    for i in chosen:
        path, value = PROBLEMS[i]
        put(doc, tuple(path.split(".")), copy.deepcopy(value))
    return scene_case("multi_problem", ", ".join(PROBLEMS[i][0] for i in chosen), "refuse", doc)
