"""Foam stage, maps to 3D triangles: candidates (Eq 12), marching squares, lifting the triangles
to 3D (Eq 9-10), against NumPy references and invariants."""
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from foam_warp.foam.state import TriangleState
from foam_warp.kernels import foam_emit, marching_squares
from foam_warp.screen.camera import Camera
from foam_warp.screen.maps import MapState
from raycast import sphere_depth_map

H_SPACING = 2.0
# Area (in cells) that marching squares with midpoint vertices fills, per number of inside
# corners; two inside corners count 1/2 when adjacent and 3/4 when diagonal (saddle, connected).
CASE_AREA = {0: 0.0, 1: 0.125, 3: 0.875, 4: 1.0}
CASE_TRIS = {0: 0, 1: 1, 3: 3, 4: 2}


def make_camera(nx=40, ny=30, h=H_SPACING, eye=(0.5, 0.5, 2.5), target=(0.5, 0.5, 0.5)):
    return Camera(
        SimpleNamespace(position=eye, look_at=target, up=(0.0, 1.0, 0.0), fov_deg=45.0, near=0.05, far=20.0),
        SimpleNamespace(resolution=(nx, ny), spacing=h),
    )


def np_project(P, W, H, x):
    p = P @ np.append(x, 1.0)
    return np.array([W * (0.5 + 0.5 * p[0] / p[3]), H * (0.5 + 0.5 * p[1] / p[3]), p[2]])


def np_unproject(Q, W, H, xp, yp, zp):
    X, Y = 2.0 * xp / W - 1.0, 2.0 * yp / H - 1.0
    w = (1.0 - Q[3, 2] * zp) / (Q[3, 0] * X + Q[3, 1] * Y + Q[3, 3])
    return (Q @ np.array([X * w, Y * w, zp, w]))[:3]


def np_ms_reference(c):
    """Area (cells) and triangle count marching squares must give for binary lattice ``c``."""
    a, b = c[:-1, :-1] > 0.5, c[:-1, 1:] > 0.5
    d, e = c[1:, :-1] > 0.5, c[1:, 1:] > 0.5
    k = a.astype(int) + b + d + e
    diagonal = (k == 2) & (a == e)
    area = np.zeros(k.shape)
    tris = np.zeros(k.shape, int)
    for n in (0, 1, 3, 4):
        area[k == n] = CASE_AREA[n]
        tris[k == n] = CASE_TRIS[n]
    area[(k == 2) & ~diagonal] = 0.5
    tris[(k == 2) & ~diagonal] = 2
    area[diagonal] = 0.75
    tris[diagonal] = 4
    return area, tris


def run_marching(c, device, h=H_SPACING):
    ny, nx = c.shape
    t = TriangleState.allocate(nx, ny, device)
    cand = wp.array(c.astype(np.float32), dtype=float, device=device)
    marching_squares.marching_squares(cand, h, t.cell_tris, t.cell_offset, t.tri_xy, t.tri_count)
    n = int(t.tri_count.numpy()[0])
    return t, t.tri_xy.numpy()[:n].reshape(n, 3, 2)


def signed_areas(tri):
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def smoothstep(x, lo, hi):
    t = np.clip((np.asarray(x, np.float64) - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def sphere_maps(cam, device, centre, rho, accel):
    """Z* of the ray-cast sphere of radius ``rho`` (M = 1 where it is seen), D* = ``accel`` (Ny, Nx)."""
    nx, ny = cam.nodes
    zp, hit, _ = sphere_depth_map(cam, centre, rho)
    maps = MapState.allocate(nx, ny, device)
    maps.mask.assign(wp.array(hit.astype(np.float32), device=device))
    maps.depth_f.assign(wp.array(np.where(hit, zp, 0.0).astype(np.float32), device=device))
    maps.accel_f.assign(wp.array(accel.astype(np.float32), device=device))
    return maps, hit


def test_candidates_are_physical_ramps(device):
    """C* = M ramp(D*/dt) ramp(k): the acceleration ramp exact, the curvature of a sphere of
    radius rho read as 1/rho at two screen resolutions, uncovered nodes never candidates."""
    dt, rho = 0.02, 0.5
    for nx, ny in ((60, 45), (120, 90)):
        cam = make_camera(nx=nx, ny=ny)
        i = np.arange(nx)[None, :].repeat(ny, 0)
        accel = (i / (nx - 1)) * 20.0 * dt  # 0 .. 20 m/s^2 across the map
        maps, hit = sphere_maps(cam, device, (0.5, 0.5, 0.5), rho, accel)
        mask = hit.astype(np.float32)
        mask[:4] = 0.0
        maps.mask.assign(wp.array(mask, device=device))
        marching_squares.compute_candidates(maps.mask, maps.accel_f, maps.depth_f, cam, dt, (2.0, 15.0),
                                            (0.0, 8.0), maps.candidate)
        c = maps.candidate.numpy()
        ramp_a = smoothstep(accel / dt, 2.0, 15.0)
        assert np.all(c[mask == 0.0] == 0.0) and np.all(c[:, accel[0] / dt <= 2.0] == 0.0)
        centre = (ny // 2, slice(nx // 2 - 3, nx // 2 + 3))
        np.testing.assert_allclose(c[centre] / ramp_a[centre], smoothstep(1.0 / rho, 0.0, 8.0), atol=0.02)
        assert np.all((c >= 0.0) & (c <= 1.0))


def test_disc_area_within_two_percent(device):
    n, r = 130, 60.0
    j, i = np.mgrid[0:n, 0:n]
    c = ((i - 64.3) ** 2 + (j - 64.7) ** 2 <= r * r).astype(np.float32)
    _, tri = run_marching(c, device)
    area = signed_areas(tri)
    assert np.all(area > 0.0)
    total = area.sum() / H_SPACING**2
    assert abs(total - np.pi * r * r) <= 0.02 * np.pi * r * r
    ref_area, ref_tris = np_ms_reference(c)
    assert tri.shape[0] == ref_tris.sum()
    assert total == pytest.approx(ref_area.sum(), rel=1e-5)


def test_empty_map_gives_no_triangles(device):
    _, tri = run_marching(np.zeros((17, 21), np.float32), device)
    assert tri.shape[0] == 0


def test_every_case_per_cell_area_order_and_orientation(device):
    rng = np.random.default_rng(7)
    c = (rng.random((19, 24)) > 0.5).astype(np.float32)
    t, tri = run_marching(c, device)
    ref_area, ref_tris = np_ms_reference(c)
    assert tri.shape[0] == ref_tris.sum()
    # triangles come cell by cell in row-major order, each inside its own cell
    cells = np.repeat(np.arange(ref_tris.size), ref_tris.ravel())
    cj, ci = np.divmod(cells, c.shape[1] - 1)
    g = tri / H_SPACING
    assert np.all(g[..., 0] >= ci[:, None] - 1e-6) and np.all(g[..., 0] <= ci[:, None] + 1 + 1e-6)
    assert np.all(g[..., 1] >= cj[:, None] - 1e-6) and np.all(g[..., 1] <= cj[:, None] + 1 + 1e-6)
    area = signed_areas(tri)
    assert np.all(area > 0.0)
    per_cell = np.bincount(cells, weights=area, minlength=ref_tris.size) / H_SPACING**2
    np.testing.assert_allclose(per_cell, ref_area.ravel(), atol=1e-5)
    _, again = run_marching(c, device)
    np.testing.assert_array_equal(tri, again)


def test_lift_triangles_match_numpy_inverse(device):
    cam = make_camera(nx=24, ny=20)
    ny, nx = 20, 24
    j, i = np.mgrid[0:ny, 0:nx]
    depth = (2.0 + 0.01 * i + 0.02 * j).astype(np.float32)
    mask = np.ones((ny, nx), np.float32)
    mask[:, 15:] = 0.0
    depth[:, 15:] = 1.0e6  # uncovered nodes carry garbage: vertices next to them use the covered depth
    c = np.zeros((ny, nx), np.float32)
    c[4:12, 3:15] = 1.0
    t, tri = run_marching(c, device)
    foam_emit.lift_triangles(
        t.tri_xy, t.tri_count, wp.array(depth, device=device), wp.array(mask, device=device),
        cam.spacing, cam.Q_wp, cam.width, cam.height, t.tri_world,
    )
    world = t.tri_world.numpy()[: tri.shape[0]]
    for k in range(tri.shape[0]):
        for v in range(3):
            xp, yp = tri[k, v]
            gx, gy = xp / cam.spacing, yp / cam.spacing
            zp = 2.0 + 0.01 * min(gx, 14.0) + 0.02 * gy
            ref = np_unproject(cam.Q, cam.width, cam.height, xp, yp, zp)
            np.testing.assert_allclose(world[k, v], ref, rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(np_project(cam.P, cam.width, cam.height, world[k, v]), [xp, yp, zp],
                                       rtol=1e-4, atol=1e-3)
    assert np.any(tri[..., 0] == 14.5 * cam.spacing)
