"""A small Wavefront OBJ reader for solid meshes.

Reads ``v`` (x y z [w]) and ``f`` lines; face corners may be ``v``, ``v/vt``, ``v//vn`` or
``v/vt/vn`` with 1-based or negative (relative) vertex indices. Every other statement
(``vn``, ``vt``, ``o``, ``g``, ``s``, ``usemtl``, ``mtllib``, ...) is ignored. The file must
be UTF-8 (ASCII) text of at most ``MAX_OBJ_BYTES``, hold at least one face, and every face
must name existing vertices with finite coordinates. Errors name the file and the line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MAX_OBJ_BYTES = 256 * 2**20
"""Largest OBJ file read (256 MiB, some 5 million triangles)."""


class ObjError(ValueError):
    """A malformed OBJ file: ``path``, 1-based ``line`` (0 for the whole file) and ``reason``."""

    def __init__(self, path, line: int, reason: str):
        self.path = str(path)
        self.line = line
        self.reason = reason
        where = f"{self.path}:{line}" if line else self.path
        super().__init__(f"{where}: {reason}")


@dataclass
class ObjMesh:
    """Polygons of an OBJ file.

    points: (N, 3) float64 vertex positions; face_vertex_counts: (F,) int32 corners per face;
    face_vertex_indices: (sum of counts,) int32 0-based vertex indices.
    """

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray

    def triangles(self) -> np.ndarray:
        """(T, 3) int32 triangles, each polygon fan-triangulated from its first corner."""
        tris = []
        start = 0
        for n in self.face_vertex_counts:
            f = self.face_vertex_indices[start : start + n]
            tris.extend((f[0], f[k], f[k + 1]) for k in range(1, n - 1))
            start += n
        return np.asarray(tris, dtype=np.int32).reshape(-1, 3)


def read_obj(path) -> ObjMesh:
    """Reads the polygons of the OBJ file at ``path``; raises ObjError on malformed input."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_OBJ_BYTES + 1)
    except FileNotFoundError:
        raise ObjError(path, 0, "cannot read: file not found") from None
    except (OSError, ValueError) as err:
        raise ObjError(path, 0, f"cannot read: {getattr(err, 'strerror', None) or err}") from None
    if len(raw) > MAX_OBJ_BYTES:
        raise ObjError(path, 0, f"larger than {MAX_OBJ_BYTES // 2**20} MiB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        raise ObjError(path, line, f"not UTF-8 text (byte 0x{raw[err.start]:02x})") from None
    points: list[tuple[float, float, float]] = []
    counts: list[int] = []
    indices: list[int] = []
    face_lines: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if tokens[0] == "v":
            if len(tokens) not in (4, 5):
                raise ObjError(path, lineno, f"a vertex needs 3 coordinates (x y z [w]), got {len(tokens) - 1}")
            try:
                xyz = tuple(float(t) for t in tokens[1:4])
            except ValueError:
                raise ObjError(path, lineno, f"vertex coordinates are not numbers: {' '.join(tokens[1:])}") from None
            if not all(math.isfinite(c) for c in xyz):
                raise ObjError(path, lineno, "vertex coordinates must be finite")
            points.append(xyz)
        elif tokens[0] == "f":
            corners = tokens[1:]
            if len(corners) < 3:
                raise ObjError(path, lineno, f"a face needs at least 3 vertices, got {len(corners)}")
            face = []
            for corner in corners:
                ref = corner.split("/", 1)[0]
                try:
                    idx = int(ref)
                except ValueError:
                    raise ObjError(path, lineno, f"face vertex index is not an integer: {corner!r}") from None
                if idx > 0:
                    face.append(idx - 1)
                elif idx < 0:
                    if -idx > len(points):
                        raise ObjError(path, lineno, f"relative vertex index {idx} reaches before the first vertex "
                                       f"({len(points)} defined so far)")
                    face.append(len(points) + idx)
                else:
                    raise ObjError(path, lineno, "face vertex index 0 is invalid (OBJ indices start at 1)")
            if len(set(face)) < 3:
                raise ObjError(path, lineno, "a face needs at least 3 distinct vertices")
            counts.append(len(face))
            indices.extend(face)
            face_lines.append(lineno)
    if not counts:
        raise ObjError(path, 0, "no faces")
    start = 0
    for n, lineno in zip(counts, face_lines):
        top = max(indices[start : start + n])
        if top >= len(points):
            raise ObjError(path, lineno, f"face vertex index {top + 1} is out of range ({len(points)} vertices)")
        start += n
    return ObjMesh(
        np.asarray(points, dtype=np.float64).reshape(-1, 3),
        np.asarray(counts, dtype=np.int32),
        np.asarray(indices, dtype=np.int32),
    )
