"""Screen-space projection maps of the water: splat (Eq 1-5), filters (Eq 6), curvature (Eq 11).

``ScreenMaps`` owns the maps of one camera and fills them with a flat list of stage
calls: ``project`` (step 5 of Algorithm 1), ``filter`` (step 6 when the denoiser is
``none``, ``binomial`` or ``adaptive``; the network writes the same fields itself) and
``curvature`` (step 7). Everything is allocated at construction; the stages launch
kernels only, with no host readback, so they can be captured in a CUDA graph.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..kernels import curvature as curvature_kernels
from ..kernels import filter as filter_kernels
from ..kernels import splat as splat_kernels
from .camera import Camera

FILTER_KINDS = ("none", "binomial", "adaptive")


@dataclass
class MapState:
    """The projection maps of one frame; every field is a ``wp.array2d[float]`` of shape (Ny, Nx).

    Row j is pixel y = j*h from the bottom of the image, column i is pixel x = i*h from
    the left (see ``foam_warp.screen.camera``).

    - ``depth`` (Z): clip-space depth z' of the nearest water (Eq 4), +inf where uncovered;
      affine in the view depth w (m): ``z' = camera.depth_scale * w + camera.depth_offset``.
    - ``accel`` (D): acceleration d = |v(t+dt) - v(t)| (m/s) of the particle that won the
      depth test; 0 where uncovered.
    - ``mask`` (M): 1 where some particle covers the node, 0 elsewhere.
    - ``depth_f`` (Z*), ``accel_f`` (D*): the filtered or denoised Z and D, same units.
    - ``curvature`` (F*): mean curvature of Z* in 1/m, > 0 convex towards the camera; 0 where uncovered.
    - ``candidate`` (C*): foam candidate region, 1/0, written by the foam stage (Eq 12).
    """

    depth: wp.array2d[float]
    accel: wp.array2d[float]
    mask: wp.array2d[float]
    depth_f: wp.array2d[float]
    accel_f: wp.array2d[float]
    curvature: wp.array2d[float]
    candidate: wp.array2d[float]

    @staticmethod
    def allocate(nx: int, ny: int, device) -> "MapState":
        shape = (ny, nx)

        def empty_depth():
            return wp.full(shape, value=float("inf"), dtype=float, device=device)

        def zeros():
            return wp.zeros(shape, dtype=float, device=device)

        return MapState(depth=empty_depth(), accel=zeros(), mask=zeros(), depth_f=empty_depth(), accel_f=zeros(),
                        curvature=zeros(), candidate=zeros())


class ScreenMaps:
    """Projection maps of the water seen by ``camera`` (Kim & Kim 2022, Eq 1-6 and 11).

    ``screen`` needs ``resolution, spacing, particle_radius`` and ``filter.alpha, eta,
    max_size``. ``particle_radius = None`` means ``0.5 * dx``: the particle spacing at 8
    particles per cell (dx / 8^(1/3)), so neighbouring particles' discs overlap and the
    surface of the water has no holes. ``capacity`` is the number of particle slots of
    the water arrays (indices must fit the 32 bits of the depth key).

    Curvature options: ``max_slope`` (the depth jump, in node footprints, beyond which
    neighbours are across a discontinuity), ``flow_iterations`` (curvature-flow steps
    smoothing a copy of Z* before its curvature is taken; 0 takes it of Z* itself) and
    ``flow_rate`` (step size per footprint^2, stable up to 0.5). Z* itself is never changed.
    """

    def __init__(self, camera: Camera, screen, dx: float, capacity: int, device, max_slope: float = 5.0,
                 flow_iterations: int = 0, flow_rate: float = 0.25):
        if capacity < 0 or capacity >= 2**32:
            raise ValueError(f"particle capacity must lie in [0, 2^32), got {capacity}")
        radius = screen.particle_radius
        self.radius = float(0.5 * dx if radius is None else radius)
        if not self.radius > 0.0:
            raise ValueError(f"screen.particle_radius must be positive, got {radius}")
        if not 0.0 < flow_rate <= 0.5:
            raise ValueError(f"flow_rate must lie in (0, 0.5], got {flow_rate}")
        self.camera = camera
        self.device = wp.get_device(device)
        self.capacity = int(capacity)
        self.nx, self.ny = camera.nodes
        self.filter_config = screen.filter
        self.max_filter_size = filter_kernels.largest_odd_size(screen.filter.max_size)
        self.max_slope = float(max_slope)
        self.flow_iterations = int(flow_iterations)
        self.flow_rate = float(flow_rate)
        self.radius_scale = camera.projected_radius_scale(self.radius)
        self.radius_z = camera.depth_radius(self.radius)
        self.inv_fx = 1.0 / float(camera.projection[0, 0])
        self.inv_fy = 1.0 / float(camera.projection[1, 1])

        shape = (self.ny, self.nx)
        self.maps = MapState.allocate(self.nx, self.ny, self.device)
        self.map_key = wp.full(shape, value=wp.uint64(0xFFFFFFFFFFFFFFFF), dtype=wp.uint64, device=self.device)
        self.filter_accel = wp.zeros(shape, dtype=float, device=self.device)
        self.filter_depth = wp.zeros(shape, dtype=float, device=self.device)
        self.view_depth = wp.zeros(shape, dtype=float, device=self.device)
        self.view_depth_next = wp.zeros(shape, dtype=float, device=self.device)
        self.normal = wp.zeros(shape, dtype=wp.vec3, device=self.device)

    def project(self, particle_x, particle_dv, particle_count) -> None:
        """Eq 1-5: splats the live particles ``[0, particle_count[0])`` into Z, D and M."""
        cam = self.camera
        m = self.maps
        splat_kernels.splat_particles(particle_x, particle_count, cam.P_wp, cam.width, cam.height, cam.spacing,
                                      self.radius_scale, self.radius_z, cam.near, self.map_key)
        splat_kernels.resolve_maps(self.map_key, particle_dv, m.depth, m.accel, m.mask)

    def filter(self, kind: str, out=None) -> None:
        """Writes Z*, D* from Z, D: ``none`` copies, ``binomial`` is the n = 3 filter, ``adaptive`` Eq 6.

        out: (D*, Z*) arrays to write instead of the maps' own ``accel_f``, ``depth_f`` (an
        evaluation's target beside what the run's denoiser made)."""
        if kind not in FILTER_KINDS:
            raise ValueError(f"filter kind must be one of {FILTER_KINDS}, got {kind!r}")
        m = self.maps
        accel_f, depth_f = out if out is not None else (m.accel_f, m.depth_f)
        if kind == "none":
            wp.copy(depth_f, m.depth)
            wp.copy(accel_f, m.accel)
            return
        adaptive = kind == "adaptive"
        cfg = self.filter_config
        for axis, src, dst in ((0, (m.accel, m.depth), (self.filter_accel, self.filter_depth)),
                               (1, (self.filter_accel, self.filter_depth), (accel_f, depth_f))):
            filter_kernels.binomial_pass(src[0], src[1], m.accel, m.mask, axis, adaptive, 3, cfg.alpha, cfg.eta,
                                         self.max_filter_size, dst[0], dst[1])

    def curvature(self) -> None:
        """Eq 11: F*, the mean curvature (1/m) of Z*, after ``flow_iterations`` curvature-flow steps."""
        m = self.maps
        cam = self.camera
        curvature_kernels.view_depth(m.depth_f, m.mask, cam.depth_scale, cam.depth_offset, self.view_depth)
        depth, depth_next = self.view_depth, self.view_depth_next
        for _ in range(self.flow_iterations):
            self._curvature_of(depth)
            curvature_kernels.curvature_flow(depth, m.mask, m.curvature, self.inv_fx, self.inv_fy, self.flow_rate,
                                             depth_next)
            depth, depth_next = depth_next, depth
        self._curvature_of(depth)

    def _curvature_of(self, depth_view) -> None:
        m = self.maps
        curvature_kernels.surface_normal(depth_view, m.mask, self.inv_fx, self.inv_fy, self.max_slope, self.normal)
        curvature_kernels.mean_curvature(depth_view, m.mask, self.normal, self.inv_fx, self.inv_fy, self.max_slope,
                                         m.curvature)

    def channel_arrays(self) -> dict[str, wp.array]:
        """The device maps keyed by EXR channel name (units: ``io.exr.MAP_UNITS``)."""
        m = self.maps
        return {"Z": m.depth, "D": m.accel, "Zstar": m.depth_f, "Dstar": m.accel_f,
                "F": m.curvature, "C": m.candidate, "M": m.mask}

    def channels(self) -> dict[str, np.ndarray]:
        """The maps as float32 NumPy arrays (Ny, Nx) keyed by EXR channel name (units: ``io.exr.MAP_UNITS``).

        Synchronisation point: reads every map back to the host.
        """
        return {k: a.numpy() for k, a in self.channel_arrays().items()}
