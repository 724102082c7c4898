"""OpenEXR files of the projection maps and false-colour PNG previews (docs/design.md#outputs).

``maps/NNNN.exr`` holds float32 channels Z, D, Zstar, Dstar, F, C and M of one frame
(NNNN = frame number = USD time code), the 4x4 projection-view matrix P as an M44d
attribute ``P`` (column-vector convention, row-major) and the units as string attributes
``units`` (one line per channel) and ``units.<channel>``.

Orientation: the maps' row 0 is the bottom of the image (OpenGL, y up) while EXR and
PNG store the top scanline first, so rows are flipped on writing, and flipped back by
``read_maps``: viewers show the image upright and readers get the maps' own indexing.

OpenEXR's Python binding writes non-contiguous arrays as garbage without an error,
rejects float64 and mutates the header dict it is given (docs/design.md#known-traps): every
channel goes through ``np.ascontiguousarray(..., np.float32)`` and each file gets a
fresh header. Files are written under a temporary name and renamed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_output_path, atomic_write

MAP_CHANNELS = ("Z", "D", "Zstar", "Dstar", "F", "C", "M")

MAP_UNITS = {
    "Z": "z' = P[2].(x, 1): clip-space depth before perspective division, affine in the view depth w (m): "
         "z' = depth_scale * w + depth_offset (header attributes); +inf where uncovered",
    "D": "m/s: |v(t+dt) - v(t)| of the nearest particle; 0 where uncovered",
    "Zstar": "as Z, after the filter or denoiser",
    "Dstar": "as D, after the filter or denoiser",
    "F": "1/m: mean curvature of Zstar, > 0 convex towards the camera; 0 where uncovered",
    "C": "foam candidate weight C* in [0, 1] (Eq 12 ramps); > 0 inside the candidate region",
    "M": "1 covered by water / 0 empty",
}
"""Units of the map channels, keyed by their EXR channel names."""


def write_maps(path, channels: dict[str, np.ndarray], P: np.ndarray, units: dict[str, str] | str | None = None,
               attributes: dict | None = None) -> Path:
    """Writes map channels (each (Ny, Nx), row 0 at the bottom) to the EXR file ``path``.

    ``channels`` maps channel names (normally ``MAP_CHANNELS``) to 2D arrays of one shape;
    ``P`` is the 4x4 projection-view matrix; ``units`` is a dict channel -> unit string that
    overrides ``MAP_UNITS`` for the channels it names (or one string for all); ``attributes``
    adds string or float header attributes. The header also carries ``depth_scale`` and
    ``depth_offset`` read off P (``w = (Z - depth_offset) / depth_scale`` is the view depth
    in metres). Returns the path.
    """
    import OpenEXR

    if not channels:
        raise ValueError("write_maps needs at least one channel")
    shape = None
    pixels = {}
    for name, array in channels.items():
        a = np.asarray(array)
        if a.ndim != 2:
            raise ValueError(f"channel {name!r} must be 2D, got shape {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise ValueError(f"channel {name!r} has shape {a.shape}, the others {shape}")
        pixels[name] = np.ascontiguousarray(a[::-1], dtype=np.float32)
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (4, 4):
        raise ValueError(f"P must be 4x4, got shape {P.shape}")

    # P = projection @ view: row 3 is -(view row 3), row 2 is proj22 * (view row 3) + proj23 e_4.
    depth_scale = float(np.linalg.norm(P[2, :3]))
    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        "P": np.ascontiguousarray(P),
        "P_convention": "projection @ view, OpenGL, acts on column vectors [x, y, z, 1]; row 0 of the "
                        "maps is the bottom of the image (stored flipped: the first scanline is the top)",
        "depth_scale": depth_scale,
        "depth_offset": float(P[2, 3] - depth_scale * P[3, 3]),
    }
    if isinstance(units, str):
        header["units"] = units
    else:
        unit_of = {k: MAP_UNITS[k] for k in pixels if k in MAP_UNITS} | dict(units or {})
        header["units"] = "\n".join(f"{k}: {v}" for k, v in unit_of.items())
        for k, v in unit_of.items():
            header[f"units.{k}"] = str(v)
    for k, v in (attributes or {}).items():
        header[k] = v if isinstance(v, (str, np.ndarray)) else float(v)

    path = Path(path)
    with atomic_output_path(path) as tmp:
        OpenEXR.File(header, pixels).write(str(tmp))
    return path


def read_maps(path) -> tuple[dict[str, np.ndarray], dict]:
    """Reads an EXR written by :func:`write_maps`: (channels as float32 (Ny, Nx) arrays, header dict)."""
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        header = dict(f.header())
        channels = {name: np.ascontiguousarray(ch.pixels[::-1], dtype=np.float32)
                    for name, ch in f.channels().items()}
    return channels, header


_TURBO = np.array([
    [0.13572138, 4.61539260, -42.66032258, 132.13108234, -152.94239396, 59.28637943],
    [0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604],
    [0.10667330, 12.64194608, -60.58204836, 110.36276771, -89.90310912, 27.34824973],
])


def turbo(t: np.ndarray) -> np.ndarray:
    """Google's Turbo colormap (polynomial fit by A. Mikhailov, 2019): t in [0, 1] -> RGB in [0, 1]."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    powers = np.stack([t**k for k in range(6)], axis=-1)
    return np.clip(powers @ _TURBO.T, 0.0, 1.0)


def false_colour(array: np.ndarray, mask: np.ndarray, vmin: float | None = None,
                 vmax: float | None = None) -> np.ndarray:
    """RGB uint8 image (Ny, Nx, 3) of a map in Turbo colours between vmin and vmax, uncovered nodes black.

    ``vmin``/``vmax`` default to the range of the covered values. The rows are those of
    the map (row 0 at the bottom).
    """
    a = np.asarray(array, dtype=np.float64)
    covered = np.asarray(mask) > 0
    covered &= np.isfinite(a)
    if vmin is None:
        vmin = float(a[covered].min()) if covered.any() else 0.0
    if vmax is None:
        vmax = float(a[covered].max()) if covered.any() else 1.0
    span = vmax - vmin if vmax > vmin else 1.0
    rgb = turbo((np.where(covered, a, vmin) - vmin) / span)
    rgb[~covered] = 0.0
    return np.round(rgb * 255.0).astype(np.uint8)


BAR_HEIGHT = 34
"""Rows of the colour bar under a false-colour map: a gradient and a line of text (a map too
narrow for the numbers and the label on one line gets a second line, ``BAR_LINE`` rows more)."""
BAR_LINE = 14
_GAP = 6   # pixels between the numbers and the label on one line


def _number(v: float) -> str:
    return f"{v:.3g}"


def colour_bar(width: int, vmin: float, vmax: float, label: str) -> np.ndarray:
    """RGB uint8 strip (BAR_HEIGHT, width, 3): the Turbo gradient from ``vmin`` (left) to ``vmax``
    (right) over the full width, then ``vmin``, ``label`` (the quantity and its units) and ``vmax``
    in white on black, drawn with pillow's built-in font. Where they do not fit on one line the
    label goes on a line of its own under the numbers (BAR_HEIGHT + BAR_LINE rows), in a smaller
    font where the map is narrower than the label."""
    from PIL import Image, ImageDraw, ImageFont

    width = int(width)
    font = ImageFont.load_default(size=11)
    lo, hi = _number(vmin), _number(vmax)
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    lo_w, hi_w, label_w = (measure.textlength(text, font=font) for text in (lo, hi, label))
    one_line = lo_w + label_w + hi_w + 2 * _GAP + 2 <= width
    strip = np.zeros((BAR_HEIGHT + (0 if one_line else BAR_LINE), width, 3), np.uint8)
    t = (np.arange(width) + 0.5) / max(width, 1)
    strip[2:12] = np.round(turbo(t) * 255.0).astype(np.uint8)[None]
    image = Image.fromarray(strip)
    draw = ImageDraw.Draw(image)
    y = 15
    draw.text((1, y), lo, fill=(255, 255, 255), font=font)
    draw.text((max(width - 2 - hi_w, lo_w + _GAP), y), hi, fill=(255, 255, 255), font=font)
    if one_line:
        x = min(max((width - label_w) / 2.0, lo_w + _GAP + 1), width - hi_w - _GAP - 1 - label_w)
    else:
        y += BAR_LINE
        size = 11
        while label_w > width - 2 and size > 7:   # the built-in font stays legible down to 7 px
            size -= 1
            font = ImageFont.load_default(size=size)
            label_w = draw.textlength(label, font=font)
        x = max((width - label_w) / 2.0, 1.0)
    draw.text((x, y), label, fill=(255, 255, 255), font=font)
    return np.asarray(image)


def write_false_colour_png(path, array: np.ndarray, mask: np.ndarray, vmin: float, vmax: float,
                           label: str) -> Path:
    """Writes :func:`false_colour` of a map as a PNG (upright: the map's top row first, one pixel per
    node) with :func:`colour_bar` of ``label`` (quantity and units) under it. Returns the path."""
    from PIL import Image

    rgb = false_colour(array, mask, vmin, vmax)[::-1]
    bar = colour_bar(rgb.shape[1], vmin, vmax, label)
    image = Image.fromarray(np.ascontiguousarray(np.concatenate([rgb, bar], axis=0)))
    path = Path(path)
    with atomic_write(path, "wb") as f:
        image.save(f, format="PNG")
    return path
