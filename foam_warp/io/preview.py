"""Preview frames (Kim & Kim 2022, Eq 13): water and foam particles seen from the camera, as PNG.

``PreviewRenderer.render`` splats every water particle, then every foam particle, as a 3x3
alpha blend (alpha 0.07) of water (0.8, 0.5, 0.3) and foam (1, 1, 1) over a black background
into the camera's W x H pixels; kernels/render.py makes the result independent of the order of
the particles. ``render_preview`` is the frame loop's entry point (one renderer per camera and
device, built on first use); ``write_preview`` writes the image atomically (temporary name, then
rename).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import warp as wp

from foam_warp.io.atomic import atomic_output_path
from foam_warp.kernels import render

WATER_COLOR = (0.8, 0.5, 0.3)
FOAM_COLOR = (1.0, 1.0, 1.0)
ALPHA = 0.07


class PreviewRenderer:
    """Renders W x H previews through ``camera`` (width, height in pixels, P_wp); the image
    buffers are allocated here."""

    def __init__(self, camera, device, background=(0.0, 0.0, 0.0), alpha: float = ALPHA):
        self.device = wp.get_device(device)
        self.camera = camera
        self.P = camera.P_wp
        self.width = int(round(float(camera.width)))
        self.height = int(round(float(camera.height)))
        self.background = tuple(float(c) for c in background)
        self.alpha = float(alpha)
        shape = (self.height, self.width)
        self.hits_water = wp.zeros(shape, dtype=wp.int32, device=self.device)
        self.hits_foam = wp.zeros(shape, dtype=wp.int32, device=self.device)
        self.rgb = wp.zeros((self.height, self.width, 3), dtype=wp.uint8, device=self.device)

    def render(self, water_x, water_count, foam_x=None, foam_count=None) -> np.ndarray:
        """The preview as an (H, W, 3) uint8 array, row 0 at the top. ``water_x`` / ``foam_x``:
        vec3 arrays of positions (m) with their (1,) int32 live counts. Reads the image back."""
        self.draw(water_x, water_count, foam_x, foam_count)
        return self.rgb.numpy().copy()  # a CPU array's .numpy() is a view of the buffer

    def draw(self, water_x, water_count, foam_x=None, foam_count=None) -> None:
        """Renders into the device image ``rgb`` ((H, W, 3) uint8, row 0 at the top); no readback."""
        self.hits_water.zero_()
        self.hits_foam.zero_()
        render.count_hits(water_x, water_count, self.P, self.hits_water)
        if foam_x is not None:
            render.count_hits(foam_x, foam_count, self.P, self.hits_foam)
        render.compose(self.hits_water, self.hits_foam, self.background, WATER_COLOR, FOAM_COLOR, self.alpha, self.rgb)


_RENDERERS: dict = {}


def _renderer(camera, device) -> PreviewRenderer:
    key = (id(camera), str(wp.get_device(device)))
    r = _RENDERERS.get(key)
    if r is None or r.camera is not camera:
        r = _RENDERERS[key] = PreviewRenderer(camera, device)
    return r


def render_preview(camera, water, foam, device) -> np.ndarray:
    """Preview of ``water`` (a WaterState: particle_x, particle_count) and ``foam`` (a FoamState:
    foam_x, foam_count, or None) through ``camera``: (H, W, 3) uint8, row 0 at the top."""
    r = draw_preview(camera, water, foam, device)
    return r.rgb.numpy().copy()  # a CPU array's .numpy() is a view of the buffer


def draw_preview(camera, water, foam, device) -> PreviewRenderer:
    """Renders the preview of :func:`render_preview` on the device; returns the renderer, whose
    ``rgb`` holds the image (no readback: the frame loop copies it into a host snapshot)."""
    r = _renderer(camera, device)
    if foam is None:
        r.draw(water.particle_x, water.particle_count)
    else:
        r.draw(water.particle_x, water.particle_count, foam.foam_x, foam.foam_count)
    return r


def write_preview(path, rgb: np.ndarray) -> None:
    """Write ``rgb`` ((H, W, 3) uint8) as a PNG at ``path``, through a temporary file and a rename."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(tmp, format="PNG")
