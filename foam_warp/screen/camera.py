"""The projection camera of the screen-space maps (Kim & Kim 2022, Eq 1-2 and 9-10).

Conventions (docs/design.md#conventions):

- The screen has ``W x H = (Nx*h) x (Ny*h)`` pixels for ``screen.resolution = [Nx, Ny]``
  map nodes spaced ``h = screen.spacing`` pixels apart. Map node (i, j) sits at pixel
  ``(i*h, j*h)``; maps are arrays of shape ``(Ny, Nx)`` indexed ``[j, i]``, so **row j is
  pixel y = j*h measured from the bottom of the image** (OpenGL NDC, y up): row 0 is the
  bottom edge, column 0 the left edge. Pixel (0, 0) is NDC (-1, -1), pixel (W, H) is
  NDC (1, 1); the last node row/column sits one node short of the top/right edge.
- ``view`` is a right-handed look-at matrix: the camera sits at ``position``, looks along
  -z towards ``look_at``, with +y as close to ``up`` as possible (as in OpenGL and USD).
- ``projection`` is the OpenGL perspective matrix (``gluPerspective``) with vertical field
  of view ``fov_deg``, aspect ``W/H`` and clipping planes ``near``, ``far``.
- ``P = projection @ view`` acts on column vectors ``[x, y, z, 1]^T`` (Eq 1); ``Q = P^-1``.
  For a point at view depth ``w`` (metres in front of the camera, ``w = -z_view``), the
  clip-space vector is ``(x', y', z', w)`` with ``z' = depth_scale * w + depth_offset``,
  ``depth_scale = (f+n)/(f-n)``, ``depth_offset = -2fn/(f-n)``: the depth map stores z'
  without perspective division (Eq 2), an affine function of the view depth that is
  ``-near`` on the near plane and ``far`` on the far plane.

Matrices are float64 NumPy arrays (row-major, ``M[row, col]``); ``P_wp`` and ``Q_wp`` are
their float32 ``wp.mat44`` copies for kernels.
"""
from __future__ import annotations

import math

import numpy as np
import warp as wp


def look_at(position, target, up) -> np.ndarray:
    """Right-handed world-to-view matrix (camera at the origin looking along -z, +y up)."""
    eye = np.asarray(position, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    norm = np.linalg.norm(forward)
    if not norm > 0.0:
        raise ValueError("camera.look_at must differ from camera.position")
    forward /= norm
    side = np.cross(forward, np.asarray(up, dtype=np.float64))
    side_norm = np.linalg.norm(side)
    if not side_norm > 1e-9:
        raise ValueError("camera.up must not be parallel to the viewing direction")
    side /= side_norm
    true_up = np.cross(side, forward)
    view = np.eye(4)
    view[0, :3] = side
    view[1, :3] = true_up
    view[2, :3] = -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def perspective(fov_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection (vertical field of view ``fov_deg``, aspect = width/height)."""
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"camera.fov_deg must lie in (0, 180), got {fov_deg}")
    if not 0.0 < near < far:
        raise ValueError(f"camera clipping planes need 0 < near < far, got near={near}, far={far}")
    f = 1.0 / math.tan(math.radians(fov_deg) / 2.0)
    proj = np.zeros((4, 4))
    proj[0, 0] = f / aspect
    proj[1, 1] = f
    proj[2, 2] = (far + near) / (near - far)
    proj[2, 3] = 2.0 * far * near / (near - far)
    proj[3, 2] = -1.0
    return proj


class Camera:
    """Perspective camera and screen of the projection maps, from ``camera`` and ``screen``.

    ``camera`` needs ``position, look_at, up, fov_deg (vertical), near, far``; ``screen``
    needs ``resolution = [Nx, Ny]`` and ``spacing`` (h, pixels per node). See the module
    docstring for every convention.
    """

    def __init__(self, camera, screen):
        nx, ny = (int(v) for v in screen.resolution)
        if nx < 2 or ny < 2:
            raise ValueError(f"screen.resolution needs at least 2x2 nodes, got {[nx, ny]}")
        h = float(screen.spacing)
        if not h > 0.0:
            raise ValueError(f"screen.spacing must be positive, got {h}")
        self.nodes = (nx, ny)
        self.spacing = h
        self.width = nx * h
        self.height = ny * h
        self.aspect = self.width / self.height
        self.position = np.asarray(camera.position, dtype=np.float64)
        self.look_at = np.asarray(camera.look_at, dtype=np.float64)
        self.up = np.asarray(camera.up, dtype=np.float64)
        self.fov_deg = float(camera.fov_deg)
        self.near = float(camera.near)
        self.far = float(camera.far)

        self.view = look_at(self.position, self.look_at, self.up)
        self.projection = perspective(self.fov_deg, self.aspect, self.near, self.far)
        self.P = self.projection @ self.view
        self.Q = np.linalg.inv(self.P)
        self.P_wp = wp.mat44(self.P.astype(np.float32))
        self.Q_wp = wp.mat44(self.Q.astype(np.float32))

        n, f = self.near, self.far
        self.depth_scale = (f + n) / (f - n)
        self.depth_offset = -2.0 * f * n / (f - n)
        # Eq 3: |row 1| and |row 3| of P's upper 3x3 (the view rotation is orthonormal, so
        # these are projection[0, 0] and depth_scale).
        self.row1_norm = float(np.linalg.norm(self.P[0, :3]))
        self.row3_norm = float(np.linalg.norm(self.P[2, :3]))

    def projected_radius_scale(self, radius: float) -> float:
        """``r * (W/2) * |row 1 of P's 3x3|``: divided by w it is the radius r_p in pixels (Eq 3)."""
        return radius * 0.5 * self.width * self.row1_norm

    def depth_radius(self, radius: float) -> float:
        """``r_z = r * |row 3 of P's 3x3|``: the radius in depth-map units z' (Eq 3)."""
        return radius * self.row3_norm

    def view_depth(self, z_clip):
        """View depth w (m in front of the camera) of a depth-map value z'."""
        return (np.asarray(z_clip, dtype=np.float64) - self.depth_offset) / self.depth_scale

    def project_points(self, x: np.ndarray):
        """Float64 reference of Eq 1-2: world points (N, 3) -> (x_p, y_p, z_p, w) arrays."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        c = np.concatenate([x, np.ones((len(x), 1))], axis=1) @ self.P.T
        w = c[:, 3]
        xp = self.width * (0.5 + 0.5 * c[:, 0] / w)
        yp = self.height * (0.5 + 0.5 * c[:, 1] / w)
        return xp, yp, c[:, 2], w

    def unproject_points(self, xp, yp, zp) -> np.ndarray:
        """Float64 reference of Eq 9-10: pixel coordinates and depth z' -> world points (N, 3)."""
        xp, yp, zp = (np.asarray(a, dtype=np.float64).ravel() for a in (xp, yp, zp))
        q = self.Q
        sx = 2.0 * xp / self.width - 1.0
        sy = 2.0 * yp / self.height - 1.0
        w = (1.0 - q[3, 2] * zp) / (q[3, 0] * sx + q[3, 1] * sy + q[3, 3])
        c = np.stack([sx * w, sy * w, zp, w], axis=1)
        return (c @ q.T)[:, :3]

    def usd_camera_params(self) -> dict:
        """What the USD writer needs for ``/World/Camera`` to look exactly through this camera.

        USD cameras look along their local -z with +y up, like the view frame here, so the
        camera's world transform is ``inverse(view)``. Lens values follow UsdGeomCamera
        (focal length and apertures in the same unit; only their ratio matters):
        ``vertical_aperture = 2 * focal_length * tan(fov/2)``, ``horizontal_aperture =
        vertical_aperture * W/H``, no aperture offsets, ``clipping_range = (near, far)``.

        Keys: ``focal_length, horizontal_aperture, vertical_aperture, clipping_range``
        (floats / tuple), ``projection`` ("perspective"), ``camera_to_world`` (4x4 float64,
        column-vector convention, ``inverse(view)``), ``usd_matrix`` (its transpose: the
        row-vector form to pass to ``Gf.Matrix4d`` for an ``xformOp:transform``),
        ``position``, ``look_at``, ``up``, ``fov_deg``, ``resolution`` ((W, H) pixels).
        """
        focal = 50.0
        vertical = 2.0 * focal * math.tan(math.radians(self.fov_deg) / 2.0)
        camera_to_world = np.linalg.inv(self.view)
        return {
            "projection": "perspective",
            "focal_length": focal,
            "vertical_aperture": vertical,
            "horizontal_aperture": vertical * self.aspect,
            "clipping_range": (self.near, self.far),
            "camera_to_world": camera_to_world,
            "usd_matrix": camera_to_world.T.copy(),
            "position": tuple(float(v) for v in self.position),
            "look_at": tuple(float(v) for v in self.look_at),
            "up": tuple(float(v) for v in self.up),
            "fov_deg": self.fov_deg,
            "resolution": (self.width, self.height),
        }
