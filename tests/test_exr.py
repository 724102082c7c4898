"""EXR map files and false-colour PNG previews read back equal to what was written."""
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from foam_warp.io import exr
from foam_warp.screen.camera import Camera
from foam_warp.screen.maps import ScreenMaps


def sample_channels(ny=18, nx=24, seed=0):
    rng = np.random.default_rng(seed)
    mask = (rng.random((ny, nx)) < 0.6).astype(np.float32)
    z = np.where(mask > 0, rng.uniform(1.0, 3.0, (ny, nx)), np.inf).astype(np.float32)
    d = np.where(mask > 0, rng.uniform(0.0, 2.0, (ny, nx)), 0.0).astype(np.float32)
    return {"Z": z, "D": d, "Zstar": z * 1.01, "Dstar": d * 0.5, "F": rng.normal(0, 3, (ny, nx)).astype(np.float32),
            "C": (d > 1.0).astype(np.float32), "M": mask}


def test_exr_round_trip_is_exact(tmp_path):
    ch = sample_channels()
    P = np.random.default_rng(1).normal(size=(4, 4))
    path = exr.write_maps(tmp_path / "0007.exr", ch, P, units={"F": "1/m (custom)"}, attributes={"frame": 7})
    back, header = exr.read_maps(path)
    assert set(back) == set(exr.MAP_CHANNELS)
    for name, a in ch.items():
        assert back[name].dtype == np.float32 and back[name].shape == a.shape
        np.testing.assert_array_equal(back[name], a)
    np.testing.assert_array_equal(header["P"], P)
    assert header["units.D"] == exr.MAP_UNITS["D"] and "F: 1/m (custom)" in header["units"]
    assert header["frame"] == 7.0
    assert [p.name for p in tmp_path.iterdir()] == ["0007.exr"]  # no temporary file left behind


def test_exr_accepts_views_and_float64_and_stores_upright(tmp_path):
    OpenEXR = pytest.importorskip("OpenEXR")
    base = np.arange(6 * 8, dtype=np.float64).reshape(8, 6)
    view = base.T  # (6, 8), not C-contiguous, float64
    header_units = {"Z": "m"}
    for i in range(2):  # the same units dict twice: each file has its own header
        exr.write_maps(tmp_path / f"{i}.exr", {"Z": view}, np.eye(4), units=header_units)
        back, _ = exr.read_maps(tmp_path / f"{i}.exr")
        np.testing.assert_array_equal(back["Z"], view.astype(np.float32))
    assert header_units == {"Z": "m"}
    with OpenEXR.File(str(tmp_path / "0.exr")) as f:
        raw = f.channels()["Z"].pixels
    np.testing.assert_array_equal(raw[0], view[-1])  # first scanline = top row of the map


def test_exr_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError):
        exr.write_maps(tmp_path / "a.exr", {"Z": np.zeros((3, 4)), "D": np.zeros((4, 3))}, np.eye(4))
    with pytest.raises(ValueError):
        exr.write_maps(tmp_path / "b.exr", {"Z": np.zeros(5)}, np.eye(4))
    assert list(tmp_path.iterdir()) == []


def test_false_colour_png(tmp_path):
    from PIL import Image

    a = np.linspace(0.0, 1.0, 12 * 160, dtype=np.float32).reshape(12, 160)
    mask = np.ones_like(a)
    mask[0, :] = 0.0  # bottom row uncovered
    path = exr.write_false_colour_png(tmp_path / "d.png", a, mask, 0.0, 1.0, "acceleration (m/s^2)")
    img = np.asarray(Image.open(path))
    assert img.shape == (12 + exr.BAR_HEIGHT, 160, 3) and img.dtype == np.uint8
    m, bar = img[:12], img[12:]
    assert np.all(m[-1] == 0)  # the map's row 0 is the image's bottom row, black where uncovered
    np.testing.assert_array_equal(m[0, -1], np.round(exr.turbo(1.0) * 255).astype(np.uint8))
    np.testing.assert_array_equal(m[-2, 0], np.round(exr.turbo(a[1, 0]) * 255).astype(np.uint8))
    assert np.all(m[:-1].reshape(-1, 3).sum(axis=1) > 0)
    # the bar: the gradient from vmin to vmax across the width, then white text on black
    t = (np.arange(160) + 0.5) / 160
    np.testing.assert_array_equal(bar[5], np.round(exr.turbo(t) * 255).astype(np.uint8))
    text = bar[14:]
    assert np.all(text[..., 0] == text[..., 1]) and np.all(text[..., 1] == text[..., 2])  # grey levels only
    assert (text[..., 0] > 128).sum() > 50
    # a different label draws different text
    other = np.asarray(Image.open(exr.write_false_colour_png(tmp_path / "f.png", a, mask, 0.0, 1.0, "curvature (1/m)")))
    assert not np.array_equal(other[12 + 14:], text)
    assert np.array_equal(other[:12 + 14], img[:12 + 14])


def test_colour_bar_on_a_narrow_map_keeps_its_text_apart():
    """At 200 px the numbers and the curvature label share a line; at 100 px (a small screen) the
    label moves to a line of its own instead of being drawn over the numbers."""
    label = "mean curvature F* (1/m)"
    wide = exr.colour_bar(200, -46.9, 46.9, label)
    assert wide.shape == (exr.BAR_HEIGHT, 200, 3)
    narrow = exr.colour_bar(100, -46.9, 46.9, label)
    assert narrow.shape == (exr.BAR_HEIGHT + exr.BAR_LINE, 100, 3)
    first = (narrow[14:14 + exr.BAR_LINE, :, 0] > 96).any(axis=0)   # columns inked on the numbers' line
    assert first[:20].any() and first[-20:].any() and not first[40:60].any()   # -46.9 ... 46.9, nothing between
    second = (narrow[14 + exr.BAR_LINE:, :, 0] > 96).any(axis=0)
    assert second.sum() > 50   # the label, on its own line


def test_maps_from_a_splat_round_trip(device, tmp_path):
    screen = SimpleNamespace(resolution=[32, 24], spacing=2.0, particle_radius=0.06,
                             filter=SimpleNamespace(alpha=12.0, eta=0.05, max_size=15))
    cam = Camera(SimpleNamespace(position=(0.0, 0.5, 3.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                                 fov_deg=40.0, near=0.1, far=10.0), screen)
    maps = ScreenMaps(cam, screen, 0.05, 500, device)
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.5, 0.5, size=(500, 3)).astype(np.float32)
    dv = rng.uniform(0.0, 1.0, size=500).astype(np.float32)
    maps.project(wp.array(x, dtype=wp.vec3, device=device), wp.array(dv, dtype=float, device=device),
                 wp.array([500], dtype=wp.int32, device=device))
    maps.filter("binomial")
    maps.curvature()
    ch = maps.channels()
    path = exr.write_maps(tmp_path / "0001.exr", ch, cam.P)
    back, header = exr.read_maps(path)
    for name, a in ch.items():
        np.testing.assert_array_equal(back[name], a)
    assert np.isposinf(back["Z"][back["M"] == 0]).all()
    np.testing.assert_array_equal(header["P"], cam.P)
    np.testing.assert_allclose([header["depth_scale"], header["depth_offset"]], [cam.depth_scale, cam.depth_offset],
                               rtol=1e-6)  # float attributes are float32; P itself is an exact M44d
