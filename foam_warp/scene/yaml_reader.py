"""Reading YAML for scene files: YAML 1.2 scalars, bounded size, no duplicate keys.

PyYAML's SafeLoader follows YAML 1.1: it reads ``1e-5`` as a string, ``on``/``no`` as
booleans and keeps the last of duplicate keys (docs/design.md#known-traps). ``SceneLoader``
resolves plain scalars as YAML 1.2's core schema does instead (decimal integers, floats
with or without a dot, ``true``/``false``, ``null``), and duplicate keys are rejected with
their line numbers.

Hostile files are rejected before anything is built from them: a scene file holds at most
``MAX_SCENE_BYTES``, nests at most ``MAX_DEPTH`` levels (checked while the node tree is
composed, so a 20,000-deep ``[[[[...`` stops at level ``MAX_DEPTH + 1``) and holds at most
``MAX_VALUES`` values, counted while composing (aliases included, so composing stops early) and
again with every alias expanded (on the node graph, each shared node once, so an alias bomb is
measured without being expanded). Recursive aliases are
refused. All of this happens before the Python objects are constructed and validated.
"""
from __future__ import annotations

import re

import yaml

from .errors import SceneError, format_key_path

MAX_SCENE_BYTES = 2**20
"""Largest scene file (and ``--set`` value): 1 MiB. PyYAML's pure-Python reader takes about a
second per MiB, or per 50,000 values."""
MAX_DEPTH = 32
"""Deepest nesting of mappings and lists; a scene needs 6 (solids[0].motion.keyframes[0].position[0])."""
MAX_VALUES = 50_000
"""Most values (scalars, lists and mappings, keys included), as written and after alias
expansion; a scene needs a few hundred (7,000 keyframes would reach it)."""


class SceneLoader(yaml.SafeLoader):
    """A SafeLoader with YAML 1.2 core-schema scalars and a bounded nesting depth (see the module docstring)."""

    yaml_implicit_resolvers = {}

    def __init__(self, stream):
        super().__init__(stream)
        self._path: list = []
        self._composed = 0

    def compose_node(self, parent, index):
        if parent is None:
            part = None
        elif isinstance(index, yaml.ScalarNode):
            part = index.value
        elif isinstance(index, int):
            part = index
        else:
            part = "<key>"
        if part is not None:
            self._path.append(part)
        try:
            if len(self._path) > MAX_DEPTH:
                raise _TooLarge(tuple(self._path), f"nested deeper than {MAX_DEPTH} levels")
            self._composed += 1
            if self._composed > MAX_VALUES:
                raise _TooLarge(tuple(self._path[:1]), f"the file holds more than {MAX_VALUES:,} values")
            return super().compose_node(parent, index)
        finally:
            if part is not None:
                self._path.pop()

    def construct_object(self, node, deep=False):
        try:
            return super().construct_object(node, deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, KeyError, AttributeError, OverflowError) as e:  # e.g. !!int abc, a 5,000-digit int
            reason = str(e).split(";")[0] if str(e) else type(e).__name__
            raise yaml.constructor.ConstructorError(None, None, f"cannot read {node.value!r:.40} as {node.tag.rsplit(':', 1)[-1]} "
                                                    f"({reason})", node.start_mark) from None


class _TooLarge(Exception):
    def __init__(self, path: tuple, reason: str):
        self.path = path
        self.reason = reason


_RESOLVERS = [
    ("tag:yaml.org,2002:bool", r"^(?:true|True|TRUE|false|False|FALSE)$", "tTfF"),
    ("tag:yaml.org,2002:int", r"^[-+]?(?:0|[1-9][0-9_]*)$", "-+0123456789"),
    ("tag:yaml.org,2002:float",
     r"""^(?:[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?
         |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
         |[-+]?\.(?:inf|Inf|INF)
         |\.(?:nan|NaN|NAN))$""", "-+0123456789."),
    ("tag:yaml.org,2002:null", r"^(?:~|null|Null|NULL|)$", ["~", "n", "N", ""]),
    ("tag:yaml.org,2002:merge", r"^(?:<<)$", "<"),
]
for _tag, _pattern, _first in _RESOLVERS:
    SceneLoader.add_implicit_resolver(_tag, re.compile(_pattern, re.X), list(_first))


def parse_yaml(text: str, file) -> object:
    """Parses one YAML document with ``SceneLoader``; oversized input, duplicate keys and
    syntax errors raise SceneError."""
    if len(text) > MAX_SCENE_BYTES:
        raise SceneError(file, None, f"holds {len(text):,} characters; a scene holds at most {MAX_SCENE_BYTES:,}")
    loader = None
    try:
        loader = SceneLoader(text)
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expanded_size(node)
        _reject_duplicates(node, (), file, set())
        return loader.construct_document(node)
    except _TooLarge as e:
        raise SceneError(file, _short_path(e.path), e.reason) from None
    except yaml.reader.ReaderError as e:
        line = text.count("\n", 0, e.position) + 1
        column = e.position - (text.rfind("\n", 0, e.position) + 1) + 1
        raise SceneError(file, None, f"line {line}, column {column}: control character "
                                     f"U+{e.character:04X} is not allowed in a scene file") from None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        what = f"{e.context}: {e.problem}" if e.context and e.problem else e.problem or e.context
        raise SceneError(file, None, f"{where}{what}") from None
    except yaml.YAMLError as e:
        raise SceneError(file, None, "invalid YAML: " + " ".join(str(e).split())) from None
    finally:
        if loader is not None:
            loader.dispose()


def _check_expanded_size(root: yaml.Node) -> None:
    """Raises _TooLarge when the tree below ``root``, every alias expanded, is deeper than
    MAX_DEPTH or holds more than MAX_VALUES values, or an alias refers to its own ancestor.

    Each node's expanded (size, height) is computed once and reused wherever an alias
    repeats it, so the cost is linear in the file whatever the expansion is."""
    known: dict[int, tuple[int, int]] = {}
    active: set[int] = set()

    def measure(node: yaml.Node, path: tuple) -> tuple[int, int]:
        key = id(node)
        if len(path) > MAX_DEPTH:
            raise _TooLarge(path, f"nested deeper than {MAX_DEPTH} levels with its aliases expanded")
        if key in active:
            raise _TooLarge(path, "an alias refers to a mapping or list that contains it (a recursive structure)")
        if key not in known:
            active.add(key)
            if isinstance(node, yaml.MappingNode):
                children = [(k, (*path, "<key>")) for k, _ in node.value]
                children += [(v, (*path, k.value if isinstance(k, yaml.ScalarNode) else "<key>")) for k, v in node.value]
            elif isinstance(node, yaml.SequenceNode):
                children = [(item, (*path, i)) for i, item in enumerate(node.value)]
            else:
                children = []
            size, height = 1, 0
            for child, child_path in children:
                child_size, child_height = measure(child, child_path)
                size += child_size
                height = max(height, child_height + 1)
                if size > MAX_VALUES:
                    raise _TooLarge(path[:1], f"holds more than {MAX_VALUES:,} values with its aliases expanded")
            active.discard(key)
            known[key] = (size, height)
        size, height = known[key]
        if len(path) + height > MAX_DEPTH:
            raise _TooLarge(path, f"nested deeper than {MAX_DEPTH} levels with its aliases expanded")
        return known[key]

    measure(root, ())


def _short_path(path: tuple) -> str | None:
    text = format_key_path(path)
    if len(text) > 60:
        text = format_key_path(path[:4]) + "..."
    return text or None


def _reject_duplicates(node: yaml.Node, loc: tuple, file, seen_nodes: set) -> None:
    if id(node) in seen_nodes:  # an alias: already checked
        return
    seen_nodes.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first_line: dict[tuple, int] = {}
        for key_node, value_node in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else id(key_node)
            line = key_node.start_mark.line + 1
            if key_node.tag != "tag:yaml.org,2002:str":
                shown = key_node.value if isinstance(key_node, yaml.ScalarNode) else "a list or mapping"
                raise SceneError(file, format_key_path(loc) or None, f"line {line}: a key must be a name, not "
                                                                    f"{shown!r:.40} ({key_node.tag.rsplit(':', 1)[-1]})")
            if (key_node.tag, key) in first_line:
                raise SceneError(file, format_key_path((*loc, key)),
                                 f"duplicate key on line {line} (first on line {first_line[key_node.tag, key]})")
            first_line[key_node.tag, key] = line
            _reject_duplicates(value_node, (*loc, key), file, seen_nodes)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _reject_duplicates(item, (*loc, i), file, seen_nodes)
