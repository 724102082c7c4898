"""The building blocks of the scene schema (``schema``, ``objects``): the value types and their
bounds, the strict base model, the error a validator raises at a key, and the check of the keys
that belong to one shape or type.

Every size, count, coordinate and string of a scene has an upper bound here, chosen far
beyond any real scene and low enough that no finite value overflows float32 on the device,
hangs a kernel, or overflows an estimate before the memory check (``foam_warp.device``) sees it.
"""
from __future__ import annotations

import math
import unicodedata
from typing import Annotated

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from .errors import format_key_path, show_value


def _fixed_list(n: int, what: str):
    def convert(value):
        if isinstance(value, (list, tuple)):
            if len(value) != n:
                raise ValueError(f"must be a list of {n} {what} (got {len(value)} items)")
            return tuple(value)
        raise ValueError(f"must be a list of {n} {what} (got {show_value(value)})")

    return BeforeValidator(convert)


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    n = math.sqrt(sum(c * c for c in v))
    if n == 0.0:
        raise ValueError("must not be the zero vector")
    if abs(n - 1.0) < 1e-12:  # already unit: keep it bit for bit, so resolved scenes re-validate unchanged
        return tuple(v)
    return tuple(c / n for c in v)


MAX_MAGNITUDE = 1e6
"""Bound on every coordinate, length and vector component (m, m/s, m/s^2): 1000 km."""
MIN_EXTENT = 1e-3
"""Smallest extent of the domain along each axis (m)."""
MAX_FRAMES = 1_000_000
MAX_STEPS_PER_FRAME = 10_000
MAX_MAP_NODES = 8192
"""Map nodes along each screen axis."""
MAX_FILTER_SIZE = 63
"""Largest filter: its binomial weights sum to 2^(n-1), which with the depths and accelerations
they weigh must stay far inside float32 (2^127 overflows)."""
MAX_SPLAT_RADIUS_CELLS = 8
"""screen.particle_radius is at most this many cells: every particle splats a disc of nodes."""
MAX_LIST = 1024
"""Most entries of fluid.blocks, solids, emitters and forces (keyframes: MAX_KEYFRAMES)."""
MAX_KEYFRAMES = 10_000
MAX_TEXT = 4096
"""Longest string (a path: Linux's PATH_MAX)."""
MAX_NAME = 100
"""Longest scene or solid name: it names files (``<name>.topology.usda``) and USD prims."""
MAX_SEED = 2**31 - 1
FLOAT32_MAX = 3.4e38


def _printable(text: str) -> str:
    for i, ch in enumerate(text):
        if unicodedata.category(ch) in ("Cc", "Cs"):
            raise ValueError(f"must not contain control characters (got {show_value(text)}: U+{ord(ch):04X} at "
                             f"character {i + 1})")
    return text


Text = Annotated[str, Field(min_length=1, max_length=MAX_TEXT), AfterValidator(_printable)]
"""A non-empty string without control characters (paths)."""
Real = Annotated[float, Field(ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE)]
Vec3 = Annotated[tuple[Real, Real, Real], _fixed_list(3, "numbers")]
"""A point or vector, ``[x, y, z]``, each component within +-MAX_MAGNITUDE."""
Direction = Annotated[Vec3, AfterValidator(_unit)]
"""A non-zero direction, normalised to unit length when the scene is loaded."""
Positive = Annotated[float, Field(gt=0)]
Length = Annotated[float, Field(gt=0, le=MAX_MAGNITUDE)]
"""A positive length (m) of at most MAX_MAGNITUDE."""


class InvalidAt(ValueError):
    """A validation problem at ``path`` (a loc tuple) below the model that raised it.

    Raised inside validators; the loader appends ``path`` to pydantic's location so the
    message names the exact key (``solids[1].center``)."""

    def __init__(self, path: tuple, reason: str):
        self.path = tuple(path)
        self.reason = reason
        super().__init__(f"{format_key_path(self.path)}: {reason}")


REQUIRED = ...
"""Marks a shape- or type-specific key that must be given (see ``check_variant``)."""


def check_variant(model: BaseModel, selector: str, spec: dict[str, dict[str, object]]) -> None:
    """Checks the keys that belong to one value of ``selector`` (a shape or a motion type).

    ``spec[kind]`` maps each key used by ``kind`` to its default (``REQUIRED`` or None for
    none). Keys of other kinds must be absent (None); missing defaults are filled in."""
    kind = getattr(model, selector)
    own = spec[kind]
    specific = set().union(*spec.values())
    for name in type(model).model_fields:
        if name not in specific:
            continue
        value = getattr(model, name)
        if name not in own:
            if value is not None:
                raise InvalidAt((name,), f"not used by {selector} {kind}")
        elif value is None:
            if own[name] is REQUIRED:
                raise InvalidAt((name,), f"required for {selector} {kind}")
            setattr(model, name, own[name])


class StrictModel(BaseModel):
    """Unknown keys are errors, no number is read from a string, non-finite numbers are rejected."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
