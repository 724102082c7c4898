"""The building blocks of the scene schema (``schema``, ``objects``): the value types and their
bounds, the strict base model, the error a validator raises at a key, and the check of the keys
that belong to one shape or type.

Every number of a scene has a lower and an upper bound here, each with its reason. Upper bounds
are chosen far beyond any real scene and low enough that no finite value overflows float32 on the
device, hangs a kernel, or overflows an estimate before the memory check (``foam_warp.device``)
sees it. Lower bounds keep what only multiplies or divides (tolerances, time gaps, clipping planes,
pixel spacing) within float32's precision, so that no accepted value makes a matrix singular, a
speed infinite or a solve unending.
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
MIN_LENGTH = 1e-6
"""Shortest length (m): about the smallest cell of any domain (MIN_EXTENT / 1024 cells); no grid
resolves anything shorter."""
MAX_FRAMES = 1_000_000
MAX_STEPS_PER_FRAME = 10_000
MAX_MAP_NODES = 8192
"""Map nodes along each screen axis."""
MAX_FILTER_SIZE = 63
"""Largest filter: its binomial weights sum to 2^(n-1), which with the depths and accelerations
they weigh must stay far inside float32 (2^127 overflows)."""
MIN_CELL_PER_COORDINATE = 2.0**-13
"""A cell spans at least this fraction of the domain's farthest coordinate from the origin: 2^10
float32 steps there (2^-23 each), so positions keep 10 bits below the cell size."""
MAX_SPLAT_RADIUS_CELLS = 8
"""screen.particle_radius is at most this many cells: every particle splats a disc of nodes."""
MIN_SPLAT_RADIUS_CELLS = 0.01
"""screen.particle_radius is at least this many cells: smaller particles cover a ten-thousandth of
their cell's area and the maps see scattered dots, not a surface."""
MAX_LIST = 1024
"""Most entries of fluid.blocks, solids, emitters and forces (keyframes: MAX_KEYFRAMES)."""
MAX_KEYFRAMES = 10_000
MAX_TEXT = 4096
"""Longest string (a path: Linux's PATH_MAX)."""
MAX_NAME = 100
"""Longest scene or solid name: it names files (``<name>.topology.usda``) and USD prims."""
MAX_SEED = 2**31 - 1
FLOAT32_MAX = 3.4e38
FLOAT32_EPS = 2.0**-23
"""float32's relative precision (1.19e-7): the device computes in float32."""
MAX_PARTICLES = 2**31 - 1
"""Most water and foam particles: counts and indices are int32 on the device."""
MAX_TIME = 1e9
"""Latest time of a scene (s): the longest run, MAX_FRAMES frames at the lowest fps (1e-3)."""
MIN_TOLERANCE = 1e-6
"""Smallest pressure tolerance: about 10 float32 epsilons. A float32 CG cannot reduce the relative
residual much below its precision, so a smaller tolerance runs every solve to max_iterations."""
MIN_NEAR = 1e-4
"""Nearest near plane (m), 0.1 mm."""
MIN_DEPTH_RATIO, MAX_DEPTH_RATIO = 2.0, 1e7
"""Range of far / near. The depth map stores z' = s w + o, s = (f + n) / (f - n), in float32: far
>= 2 near keeps s <= 3, so z' resolves view depths w as finely as float32 does; far <= 1e7 near
keeps s = 1 + 2 n / f + ... distinct from 1 in float32 (2 / 1e7 > FLOAT32_EPS), or the projection
and its inverse, which the kernels use in float32, turn singular."""
MIN_FOV_DEG, MAX_FOV_DEG = 1.0, 170.0
"""Field of view (degrees): below 1 degree the default camera stands over a hundred domain radii
away, where float32 positions no longer resolve the domain's detail; beyond 170 degrees a pinhole
projection stretches the edges of the view more than a hundredfold."""
MAX_SCREEN_PIXELS = 2**16
"""Largest screen width or height W = Nx h, H = Ny h (pixels): pixel coordinates are float32, which
up to 2^16 still resolve 1/256 of a pixel."""
MIN_DURATION = 1e-4
"""Shortest time span a key gives (s: keyframe gaps, foam lifetimes): a tenth of the shortest frame
(fps <= 10,000)."""
MAX_SPEED = MAX_MAGNITUDE
"""Fastest motion of a keyframed object (m/s), the bound of every velocity."""
MAX_ANGULAR_SPEED = MAX_MAGNITUDE
"""Fastest rotation (rad/s), the bound of angular_velocity."""
MAX_FOAM_RATE = float(MAX_PARTICLES)
"""foam.rate's bound (particles per m^2 and s): at this rate one square metre of candidate surface
fills the largest foam capacity (MAX_PARTICLES) within a second, so a higher rate only drops
particles (and kernels/foam_emit.py's per-triangle cap MAX_EXPECTED would bind on ever smaller
triangles)."""
MAX_WEBER = 1e18
"""Bound of the Weber ramp: above the Weber number of water at the velocity bound (1e6 m/s over
1 cm: rho u^2 L / sigma = 1.4e17)."""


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
Length = Annotated[float, Field(ge=MIN_LENGTH, le=MAX_MAGNITUDE)]
"""A length (m) from MIN_LENGTH to MAX_MAGNITUDE."""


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
