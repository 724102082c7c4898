"""The emission's curvature at a crest's scale (kernels/crest.py, ``crest_curvature``) against
exact ray-cast surfaces: a tilted plane reads 0, a sphere 1/rho (-1/rho seen from inside), a
cylinder 1/(2 rho), the same on two screen resolutions."""
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from foam_warp.kernels import crest
from foam_warp.screen.camera import Camera
from raycast import cylinder_depth_map, plane_depth_map, sphere_depth_map


@wp.kernel
def crest_kernel(
    depth_f: wp.array2d[float], mask: wp.array2d[float], depth_scale: float, depth_offset: float,
    inv_fx: float, inv_fy: float, scale: float, k: wp.array2d[float],
):
    j, i = wp.tid()
    if mask[j, i] > 0.5:
        k[j, i] = crest.crest_curvature(depth_f, mask, j, i, depth_scale, depth_offset, inv_fx, inv_fy, scale)


def make_camera(nx, ny, eye=(0.0, 0.6, 2.5), target=(0.0, 0.0, 0.0)):
    return Camera(
        SimpleNamespace(position=eye, look_at=target, up=(0.0, 1.0, 0.0), fov_deg=45.0, near=0.05, far=20.0),
        SimpleNamespace(resolution=(nx, ny), spacing=2.0),
    )


def crest_map(device, cam, zp, hit, scale=crest.CREST_SCALE):
    """k (Ny, Nx) of the clip-depth map ``zp`` covered where ``hit``."""
    depth = wp.array(np.where(hit, zp, 0.0).astype(np.float32), device=device)
    mask = wp.array(hit.astype(np.float32), device=device)
    k = wp.zeros(hit.shape, dtype=float, device=device)
    wp.launch(crest_kernel, dim=hit.shape, device=device,
              inputs=[depth, mask, float(cam.depth_scale), float(cam.depth_offset),
                      1.0 / float(cam.projection[0, 0]), 1.0 / float(cam.projection[1, 1]), float(scale)],
              outputs=[k])
    return k.numpy()


def facing(cam, points, normal, degrees):
    """Nodes whose surface normal is within ``degrees`` of the direction to the camera."""
    to_eye = np.asarray(cam.position) - points
    cos = np.abs(np.sum(normal * to_eye, axis=-1)) / np.linalg.norm(to_eye, axis=-1)
    return cos > np.cos(np.radians(degrees))


@pytest.mark.parametrize("tilt", [0.0, 30.0, 60.0])
def test_tilted_plane_reads_zero(device, tilt):
    """The ring-mean Laplacian it replaced read a still plane seen at a slant as curved (median
    1.2 1/m); the quadric fit in view space is exact for it, to float32 rounding. A sphere of 4 m
    through the same point with the same normal reads its 0.25 1/m there: the fit does run (up to
60 degrees: beyond tan(tilt) = 2 a ring's depths leave the continuity band of 2 R)."""
    cam = make_camera(200, 150)
    view = np.asarray(cam.position) / np.linalg.norm(cam.position)
    side = np.cross(view, (0.0, 1.0, 0.0))
    side /= np.linalg.norm(side)
    t = np.radians(tilt)
    normal = np.cos(t) * view + np.sin(t) * np.cross(side, view)  # tilted away from the view by tilt
    zp, hit, _ = plane_depth_map(cam, (0.0, 0.0, 0.0), normal)
    assert hit.mean() > 0.9
    assert np.max(np.abs(crest_map(device, cam, zp, hit)[hit])) < 0.03
    zp, hit, points = sphere_depth_map(cam, -4.0 * normal, 4.0)
    near = hit & (np.linalg.norm(points, axis=-1) < 0.4)
    k = crest_map(device, cam, zp, hit)
    assert near.sum() > 500 and np.mean(k[near] != 0.0) > 0.9
    np.testing.assert_allclose(k[near & (k != 0.0)], 0.25, atol=0.03)


@pytest.mark.parametrize("place", ["centre", "corner", "back"])
def test_sphere_reads_one_over_radius(device, place):
    cam = make_camera(200, 150)
    rho = 0.5
    centre = {"centre": (0.0, 0.0, 0.0), "corner": (0.5, 0.3, 0.0), "back": (0.0, 0.0, -0.2)}[place]
    zp, hit, points = sphere_depth_map(cam, centre, 2.0 * rho if place == "back" else rho, back=place == "back")
    radius = 2.0 * rho if place == "back" else rho
    k = crest_map(device, cam, zp, hit)
    region = hit & facing(cam, points, (points - np.asarray(centre)) / radius, 40.0)
    assert region.sum() > 200
    expected = -1.0 / radius if place == "back" else 1.0 / radius
    np.testing.assert_allclose(np.median(k[region]), expected, rtol=0.03)
    np.testing.assert_allclose(k[region], expected, rtol=0.08)


def test_cylinder_reads_half_its_curvature(device):
    cam = make_camera(200, 150)
    rho = 0.4
    zp, hit, points = cylinder_depth_map(cam, (0.0, 0.0, 0.0), (1.0, 0.2, 0.0), rho)
    k = crest_map(device, cam, zp, hit)
    u = np.array([1.0, 0.2, 0.0]) / np.linalg.norm([1.0, 0.2, 0.0])
    radial = points - np.einsum("...i,i->...", points, u)[..., None] * u
    region = hit & facing(cam, points, radial / rho, 35.0)
    assert region.sum() > 200
    np.testing.assert_allclose(k[region], 0.5 / rho, rtol=0.08)


def test_same_curvature_on_two_screens(device):
    """R is a world length: the map resolution changes which nodes the rings hit, not k."""
    medians = []
    for nx, ny in ((160, 120), (400, 300)):
        cam = make_camera(nx, ny)
        zp, hit, points = sphere_depth_map(cam, (0.0, 0.0, 0.0), 0.5)
        k = crest_map(device, cam, zp, hit)
        region = hit & facing(cam, points, points / 0.5, 30.0)
        medians.append(np.median(k[region]))
    np.testing.assert_allclose(medians[0], medians[1], rtol=0.02)
