"""Errors in what the user gave foam_warp: the scene file, command-line options, the device.

The command line prints any ``UserError`` as ``error: <message>`` and exits with code 2,
without a traceback. Other parts raise their own subclasses for user mistakes (a missing
checkpoint, say) so that they are reported the same way.
"""
from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input, reported without a traceback (exit code 2)."""


class SceneError(UserError):
    """A problem in a scene file: ``str()`` is ``<file>: <key path>: <reason>``.

    ``file`` is the scene file as given (or ``<scene>`` for a scene built from a dict),
    ``key_path`` is like ``solids[1].center`` (None when the problem has no key, such as a
    YAML syntax error) and ``reason`` says what is wrong. When validation finds several
    problems, the first is in ``file/key_path/reason`` and all of them are in ``problems``;
    the message stays one line, the first problem and a count of the rest
    (``... (and 2 more problems)``), so the command line prints one ``error:`` line.
    """

    def __init__(self, file, key_path: str | None, reason: str, more: list[tuple[str | None, str]] = ()):
        self.file = str(file)
        self.key_path = key_path
        self.reason = reason
        self.problems = [(key_path, reason), *more]
        rest = len(self.problems) - 1
        count = f" (and {rest} more problem{'s' if rest > 1 else ''})" if rest else ""
        super().__init__(_line(self.file, key_path, reason) + count)


class DeviceError(UserError):
    """The requested device does not exist, or the scene does not fit in its memory.

    ``key_path`` names the scene key to change (e.g. ``domain.resolution``), or is None;
    ``file`` the scene file, when known.
    """

    def __init__(self, reason: str, key_path: str | None = None, file=None):
        self.key_path = key_path
        self.reason = reason
        self.file = None if file is None else str(file)
        text = f"{key_path}: {reason}" if key_path else reason
        super().__init__(f"{self.file}: {text}" if self.file else text)


def _line(file: str, key_path: str | None, reason: str) -> str:
    return f"{file}: {key_path}: {reason}" if key_path else f"{file}: {reason}"


def format_key_path(loc) -> str:
    """A pydantic-style location tuple as a key path: ``('solids', 1, 'center')`` -> ``solids[1].center``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def show_value(value, limit: int = 60) -> str:
    """A short YAML-like rendering of a value the user wrote, for error messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        parts, length = [], 2
        for v in value:  # stops once the text is long enough: a value may be huge (or shared, through aliases)
            if length > limit:
                break
            parts.append(show_value(v, limit))
            length += len(parts[-1]) + 2
        text = "[" + ", ".join(parts) + ("]" if len(parts) == len(value) else ", ...]")
    elif isinstance(value, str):
        text = repr(value[: limit + 1])
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
