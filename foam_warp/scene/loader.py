"""Loading scene files: strict YAML, ``--set`` overrides, and errors that name file and key.

The YAML itself is read by ``yaml_reader`` (YAML 1.2 scalars, duplicate keys rejected, file
size, nesting depth and alias expansion bounded before anything is validated).
"""
from __future__ import annotations

import difflib
import re
import types
import typing
from pathlib import Path

from pydantic import BaseModel, ValidationError

from .errors import SceneError, format_key_path, show_value
from .fields import InvalidAt
from .schema import Scene
from .yaml_reader import MAX_SCENE_BYTES, parse_yaml

SUPPORTED_VERSIONS = (1,)


def load_scene(path, overrides: typing.Iterable[str | tuple[str, str]] = ()) -> Scene:
    """Reads, overrides and validates a scene file.

    ``overrides`` are ``KEY=VALUE`` strings as given to ``--set``: KEY is a key path such as
    ``time.dt``, ``solids.0.center`` or ``solids[0].center`` and VALUE is YAML read by the
    same loader (``1e-4``, ``[0, 1, 0]``, ``false``). An entry ``(KEY=VALUE, OPTION)`` is an
    override made by another command-line option (``("time.frames=0", "--frames")``), which
    the messages then name instead of ``--set``. Relative mesh paths are resolved against the
    scene file's folder. Any problem raises :class:`SceneError`."""
    file = str(path)
    p = Path(path)
    try:
        with open(p, "rb") as f:  # at most one byte past the limit, whatever the file's size
            raw = f.read(MAX_SCENE_BYTES + 1)
    except FileNotFoundError:
        raise SceneError(file, None, "file not found") from None
    except IsADirectoryError:
        raise SceneError(file, None, "is a folder, not a scene file") from None
    except (OSError, ValueError) as e:
        raise SceneError(file, None, f"cannot be read: {getattr(e, 'strerror', None) or e}") from None
    if len(raw) > MAX_SCENE_BYTES:
        raise SceneError(file, None, f"is larger than {MAX_SCENE_BYTES // 2**20} MiB; a scene file holds at most "
                                     f"{MAX_SCENE_BYTES:,} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(file, None, f"is not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})") from None
    data = parse_yaml(text, file)
    if not isinstance(data, dict):
        got = "an empty file" if data is None else f"a {_yaml_kind(data)}"
        raise SceneError(file, None, f"the top level must be a mapping of keys (got {got})")
    overridden = {}
    for entry in overrides:
        item, option = (entry, "--set") if isinstance(entry, str) else entry
        overridden[apply_override(data, item, file)] = option
    return validate_scene(data, file=file, base_dir=p.parent, overridden=overridden)


def validate_scene(data: dict, file="<scene>", base_dir=None, overridden: typing.Mapping[str, str] = {}) -> Scene:
    """Validates a scene given as a dict (parsed YAML); problems raise :class:`SceneError`.

    ``overridden`` maps the key paths set on the command line to the option that set them
    (``--set``, ``--frames``, ``--out``), which the messages then point out."""
    version = data.get("version", 1)
    if version not in SUPPORTED_VERSIONS or isinstance(version, bool):
        supported = ", ".join(str(v) for v in SUPPORTED_VERSIONS)
        raise SceneError(file, "version", f"unsupported scene version {show_value(version)} (this foam_warp reads {supported})")
    try:
        return Scene.model_validate(data, context={"base_dir": base_dir})
    except ValidationError as e:
        problems = []
        for err in e.errors(include_url=False):
            key_path, reason = _describe(err)
            option = next((o for k, o in overridden.items()
                           if key_path == k or key_path.startswith((k + ".", k + "["))), None)
            if option is not None:
                reason += f" (set by {option})"
            problems.append((key_path or None, reason))
        raise SceneError(file, problems[0][0], problems[0][1], more=problems[1:]) from None


def _describe(err: dict) -> tuple[str, str]:
    """A pydantic error as (key path, reason)."""
    loc, kind, ctx = tuple(err["loc"]), err["type"], err.get("ctx") or {}
    got = show_value(err.get("input"))
    error = ctx.get("error")
    if isinstance(error, InvalidAt):
        return format_key_path(loc + error.path), error.reason
    if kind == "value_error":
        return format_key_path(loc), str(error)
    if kind == "extra_forbidden":
        return format_key_path(loc), _unknown_key(loc)
    reasons = {
        "missing": "required key is missing",
        "greater_than": f"must be > {_num(ctx.get('gt'))} (got {got})",
        "greater_than_equal": f"must be >= {_num(ctx.get('ge'))} (got {got})",
        "less_than": f"must be < {_num(ctx.get('lt'))} (got {got})",
        "less_than_equal": f"must be <= {_num(ctx.get('le'))} (got {got})",
        "finite_number": f"must be a finite number (got {got})",
        "float_type": f"must be a number (got {got})",
        "int_type": f"must be an integer (got {got})",
        "bool_type": f"must be true or false (got {got})",
        "string_type": f"must be a string (got {got})",
        "string_unicode": f"must be valid Unicode text (got {got})",
        "string_too_short": "must not be empty",
        "string_too_long": f"must be at most {ctx.get('max_length')} characters long (got {got})",
        "too_long": f"must hold at most {ctx.get('max_length'):,} entries" if ctx.get("max_length") else "too long",
        "string_pattern_mismatch": f"must match {ctx.get('pattern')} (got {got})",
        "literal_error": f"must be one of {ctx.get('expected')} (got {got})",
        "list_type": f"must be a list (got {got})",
        "tuple_type": f"must be a list (got {got})",
        "model_type": f"must be a mapping of keys (got {got})",
        "dict_type": f"must be a mapping of keys (got {got})",
    }
    return format_key_path(loc), reasons.get(kind, f"{err['msg']} (got {got})")


def _num(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _unknown_key(loc: tuple) -> str:
    model = _model_at(loc[:-1])
    key = loc[-1]
    if model is None:
        return "unknown key"
    names = list(model.model_fields)
    close = difflib.get_close_matches(str(key), names, n=1)
    hint = f"did you mean {close[0]!r}?" if close else "allowed: " + ", ".join(names)
    return f"unknown key {str(key)!r} ({hint})"


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The model class found at ``loc`` below Scene, or None."""
    ann = Scene
    for part in loc:
        if isinstance(part, int):
            ann = _item_type(ann, part)
        else:
            model = _model_of(ann)
            if model is None or part not in model.model_fields:
                return None
            ann = model.model_fields[part].annotation
    return _model_of(ann)


def _unwrap(ann):
    """Strips Annotated and Optional from a type annotation."""
    while True:
        origin = typing.get_origin(ann)
        if origin is typing.Annotated:
            ann = typing.get_args(ann)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            ann = args[0]
        else:
            return ann


def _model_of(ann) -> type[BaseModel] | None:
    ann = _unwrap(ann)
    return ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None


def _item_type(ann, index: int):
    ann = _unwrap(ann)
    args = typing.get_args(ann)
    if typing.get_origin(ann) is list:
        return args[0]
    if typing.get_origin(ann) is tuple and index < len(args):
        return args[index]
    return None


_KEY_PATH = re.compile(r"^(?:[A-Za-z_]\w*|\d+)(?:\.(?:[A-Za-z_]\w*|\d+)|\[\d+\])*$")


def parse_key_path(key: str) -> tuple:
    """``solids[0].center`` or ``solids.0.center`` -> ``('solids', 0, 'center')``; ValueError if malformed."""
    if not _KEY_PATH.match(key):
        raise ValueError(f"malformed key path {key!r} (expected e.g. time.dt or solids[0].center)")
    return tuple(int(tok) if tok.isdigit() else tok for tok in re.findall(r"[^.\[\]]+", key))


def apply_override(data: dict, item: str, file) -> str:
    """Applies one ``KEY=VALUE`` override to the parsed scene ``data`` in place.

    KEY must name a key of the schema; list entries (and vector components) must exist in
    ``data``. Missing sections are created. Returns KEY in canonical form (``solids[0].center``)."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep:
        raise SceneError(file, None, f"--set {item!r}: expected KEY=VALUE")
    try:
        loc = parse_key_path(key)
    except ValueError as e:
        raise SceneError(file, None, f"--set {item!r}: {e}") from None
    canonical = format_key_path(loc)
    value = parse_yaml(text, f"--set {canonical}")
    node, ann = data, Scene
    for depth, part in enumerate(loc):
        here = format_key_path(loc[:depth]) or "the scene"
        last = depth == len(loc) - 1
        if isinstance(part, str):
            model = _model_of(ann)
            if model is None or part not in model.model_fields:
                reason = _unknown_key(loc[: depth + 1]) if model is not None else f"{here} has no keys"
                raise SceneError(file, canonical, f"--set: {reason}")
            if not isinstance(node, dict):
                raise SceneError(file, canonical, f"--set: {here} is {show_value(node)} in the file, not a mapping")
            ann = model.model_fields[part].annotation
            if last:
                node[part] = value
            elif node.get(part) is None and isinstance(loc[depth + 1], str):
                node[part] = {}
            elif part not in node:
                what = "is not a list" if _item_type(ann, loc[depth + 1]) is None else "is not in the file"
                raise SceneError(file, canonical, f"--set: {format_key_path(loc[: depth + 1])} {what}")
        else:
            if not isinstance(node, list) or _item_type(ann, part) is None:
                raise SceneError(file, canonical, f"--set: {here} is not a list")
            if part >= len(node):
                raise SceneError(file, canonical, f"--set: index {part} out of range ({here} has {len(node)} {'entry' if len(node) == 1 else 'entries'})")
            ann = _item_type(ann, part)
            if last:
                node[part] = value
        if not last:
            node = node[part]
    return canonical


def _yaml_kind(value) -> str:
    return {list: "list", str: "string", int: "number", float: "number", bool: "boolean"}.get(type(value), type(value).__name__)
