"""The scene-file reference, generated from the schema: ``docs/scenes.md``.

    python -m foam_warp.scene.reference            # prints the page
    python -m foam_warp.scene.reference --write    # writes docs/scenes.md
    python -m foam_warp.scene.reference --check    # exit code 1 when docs/scenes.md is stale

Everything in the tables comes from the pydantic models of ``schema`` and ``objects`` (their JSON
schema, so the bounds inside annotated types such as ``Vec3`` are seen as well): the key paths
in the order the models declare them, the types, the defaults, the bounds (``ge``, ``gt``,
``le``, ``lt``, lengths, patterns) and the descriptions. The unit is read from the description:
its first parenthesised group that starts with an SI unit (``(m/s)``, ``(s)``, ``(1/m, Eq 12)``),
or its "per second" / "per m^2 ... per second". The checks that tie several keys together
(validators) have no JSON schema; the page lists them in words (:func:`_cross_checks`), with the
bounds of ``fields`` and ``yaml_reader``. ``tests/test_docs.py`` fails when the page on disk
differs from what this module generates.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from . import fields, yaml_reader
from .schema import Scene

PAGE = Path(__file__).resolve().parents[2] / "docs" / "scenes.md"
"""The generated page, in the repository."""

UNITS = ("m", "s", "m/s", "m/s^2", "m^2", "m^3/s", "m^4/s^2", "1/m", "rad/s", "degrees", "pixels")
"""The units a description may name in parentheses."""


def _bound(name: str) -> str:
    """A bound of ``fields`` or ``yaml_reader`` for the prose, or a pointer where it is gone."""
    for module in (fields, yaml_reader):
        if hasattr(module, name):
            return _number(getattr(module, name))
    return f"the bound `{name}` sets"


def _cross_checks() -> list[str]:
    return [
        f"A scene file holds at most {_bound('MAX_SCENE_BYTES')} bytes, nests at most {_bound('MAX_DEPTH')} levels "
        f"and holds at most {_bound('MAX_VALUES')} values, YAML aliases expanded; this is checked before the "
        "keys are validated.",
        "YAML is read as YAML 1.2: `1e-5` is a number, `yes`/`no`/`on`/`off` are strings, booleans are only "
        "`true` and `false`, and a key given twice is an error. No number is read from a string, and "
        "non-finite numbers (`.inf`, `.nan`) are refused.",
        f"`time.dt` is at most one frame (1 / `time.fps`) and at least 1 / `time.fps` / "
        f"{_bound('MAX_STEPS_PER_FRAME')} (at most that many steps a frame).",
        f"`domain.upper` exceeds `domain.lower` by at least {_bound('MIN_EXTENT')} m on every axis, and a cell "
        f"(dx) spans at least {_bound('MIN_CELL_PER_COORDINATE')} of the domain's farthest coordinate from the "
        "origin, so float32 positions resolve it.",
        "`fluid.blocks`: a box's `upper` exceeds its `lower` on every axis; every block lies inside the domain.",
        f"`camera.far` is {_bound('MIN_DEPTH_RATIO')} to {_bound('MAX_DEPTH_RATIO')} times `camera.near`; "
        f"`camera.look_at` is at least {_bound('MIN_NEAR')} m from `camera.position`; `camera.up` is not "
        "parallel to the view. A missing `position` or `look_at` is filled in with a view that frames the "
        "domain.",
        f"`screen.filter.max_size` is odd. The screen, `screen.resolution` times `screen.spacing`, is 1 to "
        f"{_bound('MAX_SCREEN_PIXELS')} pixels a side. `screen.particle_radius` is "
        f"{_bound('MIN_SPLAT_RADIUS_CELLS')} to {_bound('MAX_SPLAT_RADIUS_CELLS')} cells (dx).",
        "`foam.acceleration`, `foam.curvature`, `foam.weber` and `foam.lifetime`: the lower value is at most "
        "the upper one.",
        "Keys that belong to one shape or motion type (their description starts with it, `box:`, "
        "`rotate:`) are required or filled in for it, and refused for the others; their schema default "
        "is `null`.",
        "`solids`: names are unique (default `solid_<index>`); a mesh is an `.obj` file whose faces do not "
        "all have zero area; no solid lies wholly outside the domain at any of its poses (it may cross the "
        "walls).",
        "`emitters`: the centre lies inside the domain at every pose; `stop` is after `start`; a nozzle "
        "with zero `velocity` needs a `direction`; all emitters together add at most the domain's volume of "
        "water over the run (the domain is closed).",
        f"`motion.keyframes`: each key comes at least {_bound('MIN_DURATION')} s after the one before, and the "
        f"motion between two keys stays within {_bound('MAX_SPEED')} m/s and {_bound('MAX_ANGULAR_SPEED')} "
        "rad/s; with keyframes motion `center` may be left out (it is the first key's position) or must "
        "equal it.",
        f"`forces`: a vortex's peak acceleration, at |r| = sqrt(softening / 3), is at most "
        f"{_bound('MAX_MAGNITUDE')} m/s^2.",
    ]


def _number(v) -> str:
    """A bound or default as a reader writes it: 1e6, 0.05, 2,147,483,647, 1e-6."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) < 1e15):
        i = int(v)
        digits = str(abs(i))
        zeros = len(digits) - len(digits.rstrip("0"))
        if i != 0 and zeros >= 4:
            mantissa = digits.rstrip("0")
            head = mantissa[0] + ("." + mantissa[1:] if len(mantissa) > 1 else "")
            return f"{'-' if i < 0 else ''}{head}e{len(digits) - 1}"
        return f"{i:,}" if abs(i) >= 10_000 else str(i)
    text = f"{v:.10g}"
    if "e" in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}e{int(exponent)}"
    return text


def _value(v) -> str:
    """A default as YAML would write it."""
    if v is None:
        return "null"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, str):
        return v
    return _number(v)


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def _code(text: str) -> str:
    return f"`{text}`"


def slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    text = heading.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def unit_of(description: str) -> str:
    """The unit a description names (module docstring), or ``""``."""
    for group in re.findall(r"\(([^()]*)\)", description):
        head = re.split(r"[ ,;]", group.strip(), maxsplit=1)[0]
        if head in UNITS:
            return head
    if "per m^2" in description and "per second" in description:
        return "1/(m^2 s)"
    if "per second" in description:
        return "1/s"
    return ""


class _Schema:
    """The JSON schema of :class:`Scene`, walked section by section."""

    def __init__(self):
        self.root = Scene.model_json_schema(mode="validation")
        self.defs = self.root.get("$defs", {})

    def resolve(self, node: dict) -> dict:
        while "$ref" in node:
            node = self.defs[node["$ref"].split("/")[-1]]
        return node

    @staticmethod
    def split_optional(node: dict) -> tuple[dict, bool]:
        """(the schema without its ``null`` alternative, whether null is allowed)."""
        options = node.get("anyOf")
        if options and any(o.get("type") == "null" for o in options):
            rest = [o for o in options if o.get("type") != "null"]
            if len(rest) == 1:
                return rest[0], True
        return node, False

    def model_of(self, node: dict) -> str | None:
        """The model a ``$ref`` names, or None."""
        ref = node.get("$ref")
        return ref.split("/")[-1] if ref else None


def _bounds_of(node: dict) -> str:
    """Numeric, length and pattern bounds of one schema node."""
    parts = []
    lo, lo_open = (node["exclusiveMinimum"], True) if "exclusiveMinimum" in node else (node.get("minimum"), False)
    hi, hi_open = (node["exclusiveMaximum"], True) if "exclusiveMaximum" in node else (node.get("maximum"), False)
    if lo is not None and hi is not None:
        parts.append(f"{'(' if lo_open else '['}{_number(lo)}, {_number(hi)}{')' if hi_open else ']'}")
    elif lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {_number(lo)}")
    elif hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {_number(hi)}")
    if node.get("type") == "string":
        n_lo, n_hi = node.get("minLength"), node.get("maxLength")
        if n_lo is not None and n_hi is not None:
            parts.append(f"{_number(n_lo)} to {_number(n_hi)} characters")
        elif n_hi is not None:
            parts.append(f"at most {_number(n_hi)} characters")
        elif n_lo is not None:
            parts.append(f"at least {_number(n_lo)} characters")
        if "pattern" in node:
            parts.append(f"pattern {_code(node['pattern'])}")
    return ", ".join(parts)


_TYPE_NAMES = {"number": "number", "integer": "integer", "boolean": "boolean", "string": "string"}


def _scalar_type(node: dict) -> str:
    if "const" in node:
        return _code(_value(node["const"]))
    if "enum" in node:
        return " \\| ".join(_code(_value(v)) for v in node["enum"])
    return _TYPE_NAMES.get(node.get("type"), node.get("type", "any"))


class Row:
    def __init__(self, key, type_, unit, default, bounds, description):
        self.key, self.type, self.unit = key, type_, unit
        self.default, self.bounds, self.description = default, bounds, description

    def cells(self) -> list[str]:
        return [_code(self.key), self.type, self.unit, self.default, self.bounds, _cell(self.description)]


class _Page:
    def __init__(self):
        self.schema = _Schema()
        self.sections: list[tuple[str, str, list[Row]]] = []   # (heading, intro, rows)
        self.first_path: dict[str, str] = {}                  # model -> the path of its section

    def section_heading(self, path: str) -> str:
        return f"`{path}`"

    def link(self, path: str) -> str:
        return f"[{_code(path)}](#{slug(self.section_heading(path))})"

    def walk(self, model: str | None, path: str) -> None:
        """Adds the section of ``model`` at ``path`` (``""``: the top level) and those below it."""
        node = self.schema.root if model is None else self.schema.defs[model]
        heading = "Top level" if not path else self.section_heading(path)
        if model is not None and model in self.first_path:
            other = self.first_path[model]
            self.sections.append((heading, f"The same keys as {self.link(other)} ({model}).", []))
            return
        if model is not None:
            self.first_path[model] = path
        rows: list[Row] = []
        below: list[tuple[str, str]] = []
        required = set(node.get("required", ()))
        for name, prop in node.get("properties", {}).items():
            key = f"{path}.{name}" if path else name
            rows.append(self.row(key, name in required, prop, below))
        intro = node.get("description", "") if model is not None else (
            "A scene file is one YAML mapping; every key below it is optional except `name` and `domain`.")
        self.sections.append((heading, intro, rows))
        for sub_model, sub_path in below:
            self.walk(sub_model, sub_path)

    def row(self, key: str, required: bool, prop: dict, below: list) -> Row:
        s = self.schema
        description = prop.get("description", "")
        node, nullable = s.split_optional(prop)
        default = "required" if required else (_code(_value(prop["default"])) if "default" in prop else "")
        sub = s.model_of(node)
        bounds = ""
        if sub is not None:
            below.append((sub, key))
            type_ = f"mapping: {self.link(key)}"
            if not required and "default" not in prop:
                default = "see its keys"
        elif node.get("type") == "array" and "prefixItems" in node:
            items = [s.resolve(i) for i in node["prefixItems"]]
            kinds = {_scalar_type(i) for i in items}
            kind = kinds.pop() if len(kinds) == 1 else "value"
            type_ = f"list of {len(items)} {kind}s" if kind in _TYPE_NAMES.values() else f"list of {len(items)}"
            item_bounds = [_bounds_of(i) for i in items]
            if len(set(item_bounds)) == 1:
                bounds = f"each {item_bounds[0]}" if item_bounds[0] else ""
            else:
                bounds = "; ".join(f"[{k}] {b}" for k, b in enumerate(item_bounds) if b)
        elif node.get("type") == "array":
            item = node.get("items", {})
            item_model = s.model_of(item)
            if item_model is not None:
                below.append((item_model, f"{key}[]"))
                type_ = f"list of mappings: {self.link(key + '[]')}"
            else:
                type_ = f"list of {_scalar_type(s.resolve(item))}s"
            extent = []
            if "minItems" in node:
                extent.append(f"at least {_number(node['minItems'])}")
            if "maxItems" in node:
                extent.append(f"at most {_number(node['maxItems'])}")
            bounds = " and ".join(extent) + " entries" if extent else ""
        else:
            type_ = _scalar_type(node)
            bounds = _bounds_of(node)
        if nullable:
            type_ += " or `null`"
        return Row(key, type_, unit_of(description), default, bounds, description)

    def render(self) -> str:
        self.walk(None, "")
        out = [
            "# Scene file reference",
            "",
            "<!-- Generated by `python -m foam_warp.scene.reference --write` from the pydantic schema "
            "(foam_warp/scene/schema.py, objects.py, fields.py); do not edit by hand. "
            "tests/test_docs.py fails when this page is stale. -->",
            "",
            "A scene is a YAML file (`scenes/*.yaml` are examples). Units are SI, y is up, vectors are "
            "lists of three numbers `[x, y, z]`. Any key can be overridden on the command line with "
            "`--set 'key.path=value'` (`--set 'solids[0].motion.angular_velocity=3'`); the value is read "
            "as YAML. An unknown key, a wrong type or a value out of bounds is an error that names the "
            "file, the key path and the reason (exit code 2). `run.json` of every run holds the fully "
            "resolved scene, every default filled in.",
            "",
            "Columns: the key path (`[]` marks the entries of a list), the type, the unit, the default "
            "(`required`: no default), the bounds the schema checks (`[a, b]` closed, `(a, b]` open "
            "below) and the description.",
            "",
            "Sections: " + ", ".join(f"[{h.strip('`')}](#{slug(h)})" for h, _, _ in self.sections) + ".",
            "",
        ]
        header = ["key", "type", "unit", "default", "bounds", "description"]
        for heading, intro, rows in self.sections:
            out += [f"## {heading}", ""]
            if intro:
                out += [_doc_text(intro), ""]
            if rows:
                out.append("| " + " | ".join(header) + " |")
                out.append("|" + "---|" * len(header))
                out += ["| " + " | ".join(r.cells()) + " |" for r in rows]
                out.append("")
        out += ["## Checks across keys", "",
                "Besides the bounds of each key, loading a scene checks:", ""]
        out += [f"- {line}" for line in _cross_checks()]
        out.append("")
        return "\n".join(out)


def _doc_text(text: str) -> str:
    """A model docstring as markdown: reST double backticks to single ones, lines joined."""
    return " ".join(text.replace("``", "`").split())


def generate() -> str:
    """The page (markdown)."""
    return _Page().render()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m foam_warp.scene.reference",
                                     description="Print (or write, or check) the scene-file reference docs/scenes.md.")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help=f"write {PAGE}")
    group.add_argument("--check", action="store_true", help=f"exit with code 1 when {PAGE} is stale")
    args = parser.parse_args(argv)
    page = generate()
    if args.write:
        PAGE.parent.mkdir(parents=True, exist_ok=True)
        PAGE.write_text(page, encoding="utf-8")
        print(f"wrote {PAGE}", file=sys.stderr)
        return 0
    if args.check:
        current = PAGE.read_text(encoding="utf-8") if PAGE.is_file() else ""
        if current != page:
            print(f"{PAGE} is stale: run python -m foam_warp.scene.reference --write", file=sys.stderr)
            return 1
        return 0
    sys.stdout.write(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
