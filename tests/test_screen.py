"""Screen-space maps: camera, min-depth splat (Eq 1-5), filters (Eq 6), curvature (Eq 11), unprojection (Eq 9-10)."""
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from foam_warp.kernels import unproject as unproject_kernels
from foam_warp.screen.camera import Camera
from foam_warp.screen.maps import ScreenMaps
from raycast import sphere_depth_map


def camera_config(position=(0.3, 0.4, 3.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov_deg=40.0,
                  near=0.1, far=10.0):
    return SimpleNamespace(position=position, look_at=look_at, up=up, fov_deg=fov_deg, near=near, far=far)


def screen_config(nx=40, ny=30, spacing=2.0, particle_radius=None, alpha=12.0, eta=0.05, max_size=15):
    return SimpleNamespace(resolution=[nx, ny], spacing=spacing, particle_radius=particle_radius,
                           filter=SimpleNamespace(alpha=alpha, eta=eta, max_size=max_size))


def make_maps(device, cam_kw=None, screen_kw=None, dx=0.05, capacity=0, **kw):
    screen = screen_config(**(screen_kw or {}))
    camera = Camera(camera_config(**(cam_kw or {})), screen)
    return ScreenMaps(camera, screen, dx, capacity, device, **kw)


def run_splat(maps, x, dv, count=None):
    device = maps.device
    x = np.asarray(x, dtype=np.float32).reshape(-1, 3)
    n = len(x) if count is None else count
    px = wp.array(x, dtype=wp.vec3, device=device)
    pdv = wp.array(np.asarray(dv, dtype=np.float32), dtype=float, device=device)
    pc = wp.array([n], dtype=wp.int32, device=device)
    maps.project(px, pdv, pc)
    m = maps.maps
    return m.depth.numpy(), m.accel.numpy(), m.mask.numpy()


def reference_candidates(maps, x):
    """Float64 Eq 1-5: (candidate depth (N, Ny, Nx) with +inf outside the discs, d^2/r_p^2 (N, Ny, Nx))."""
    cam = maps.camera
    xp, yp, zp, w = cam.project_points(x)
    rp = cam.projected_radius_scale(maps.radius) / w
    rz = cam.depth_radius(maps.radius)
    nx, ny = cam.nodes
    gx = np.arange(nx) * cam.spacing
    gy = np.arange(ny) * cam.spacing
    d2 = (gx[None, None, :] - xp[:, None, None]) ** 2 + (gy[None, :, None] - yp[:, None, None]) ** 2
    q = d2 / rp[:, None, None] ** 2
    cand = zp[:, None, None] - rz * np.sqrt(np.clip(1.0 - q, 0.0, None))
    cand = np.where((q <= 1.0) & (w[:, None, None] > cam.near), cand, np.inf)
    return cand, q


def reference_maps(maps, x, dv):
    cand, q = reference_candidates(maps, x)
    winner = np.argmin(cand, axis=0)
    depth = np.min(cand, axis=0)
    covered = np.isfinite(depth)
    accel = np.where(covered, np.asarray(dv, dtype=np.float64)[winner], 0.0)
    ambiguous = np.any(np.abs(q - 1.0) < 1e-4, axis=0)
    margin = np.full(depth.shape, np.inf)
    if len(x) > 1:
        part = np.sort(cand, axis=0)
        both = np.isfinite(part[1])
        margin[both] = part[1][both] - part[0][both]
    return depth, accel, covered, ambiguous, margin


def test_camera_conventions():
    cam = Camera(camera_config(), screen_config(nx=40, ny=30, spacing=2.0))
    assert (cam.width, cam.height) == (80.0, 60.0)
    np.testing.assert_allclose(cam.P, cam.projection @ cam.view)
    np.testing.assert_allclose(cam.Q @ cam.P, np.eye(4), atol=1e-12)
    eye = np.asarray(camera_config().position)
    forward = -eye / np.linalg.norm(eye)
    xp, yp, zp, w = cam.project_points(np.stack([np.zeros(3), eye + cam.near * forward, eye + cam.far * forward]))
    np.testing.assert_allclose([xp[0], yp[0]], [40.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(zp[1:], [-cam.near, cam.far], rtol=1e-12)
    np.testing.assert_allclose(w[1:], [cam.near, cam.far], rtol=1e-12)
    np.testing.assert_allclose(cam.depth_scale * w + cam.depth_offset, zp, rtol=1e-12)
    np.testing.assert_allclose(cam.view_depth(zp), w, rtol=1e-12)
    # world up is screen up (row j grows with y), the camera's right is screen right
    up_xp, up_yp, _, _ = cam.project_points(np.array([[0.0, 0.1, 0.0], [0.1, 0.0, 0.0]]))
    assert up_yp[0] > 30.0 and up_xp[1] > 40.0
    # vertical field of view: the top edge of the screen is fov/2 above the axis
    top = cam.unproject_points([40.0], [60.0], [cam.depth_scale * 2.0 + cam.depth_offset])[0]
    angle = np.degrees(np.arccos(np.dot(top - eye, forward) / np.linalg.norm(top - eye)))
    np.testing.assert_allclose(angle, 20.0, rtol=1e-9)


def test_usd_camera_matches_projection():
    Gf = pytest.importorskip("pxr.Gf")
    cam = Camera(camera_config(position=(1.0, 1.6, 2.6), look_at=(0.7, 0.2, 0.5)), screen_config(nx=40, ny=30))
    params = cam.usd_camera_params()
    np.testing.assert_allclose(params["camera_to_world"] @ cam.view, np.eye(4), atol=1e-12)
    gcam = Gf.Camera()
    gcam.transform = Gf.Matrix4d(params["usd_matrix"].tolist())
    gcam.focalLength = params["focal_length"]
    gcam.horizontalAperture = params["horizontal_aperture"]
    gcam.verticalAperture = params["vertical_aperture"]
    gcam.clippingRange = Gf.Range1f(*params["clipping_range"])
    frustum = gcam.frustum
    np.testing.assert_allclose(np.array(frustum.ComputeViewMatrix()).T, cam.view, atol=1e-9)
    np.testing.assert_allclose(np.array(frustum.ComputeProjectionMatrix()).T, cam.projection, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(gcam.GetFieldOfView(Gf.Camera.FOVVertical), 40.0, rtol=1e-6)


def test_default_radius_is_half_dx():
    maps = make_maps("cpu", dx=0.04)
    assert maps.radius == pytest.approx(0.02)
    maps = make_maps("cpu", dx=0.04, screen_kw={"particle_radius": 0.07})
    assert maps.radius == pytest.approx(0.07)


def test_single_particle_is_a_disc_with_the_sphere_profile(device):
    maps = make_maps(device, screen_kw={"nx": 80, "ny": 60, "particle_radius": 0.25})
    x = np.array([[0.05, -0.03, 0.2]])
    depth, accel, mask = run_splat(maps, x, [0.75])
    ref_depth, _, covered, ambiguous, _ = reference_maps(maps, x, [0.75])
    xp, yp, zp, w = maps.camera.project_points(x)
    rp = maps.camera.projected_radius_scale(maps.radius) / w[0]
    assert 4.0 < rp / maps.camera.spacing < 10.0  # a disc several nodes wide
    assert covered.sum() > 50
    ok = ~ambiguous
    np.testing.assert_array_equal(mask[ok], covered[ok].astype(np.float32))
    # every covered node lies within r_p of the projected centre
    gy, gx = np.nonzero(mask)
    dist = np.hypot(gx * maps.camera.spacing - xp[0], gy * maps.camera.spacing - yp[0])
    assert dist.max() <= rp * (1 + 1e-5)
    c = covered & ok
    np.testing.assert_allclose(depth[c], ref_depth[c], rtol=2e-6, atol=2e-6)
    assert depth[c].min() == pytest.approx(zp[0] - maps.camera.depth_radius(maps.radius), abs=2e-3)
    np.testing.assert_array_equal(accel[mask > 0], 0.75)
    assert np.all(np.isposinf(depth[mask == 0])) and np.all(accel[mask == 0] == 0.0)


@pytest.mark.parametrize("near_first", [True, False])
def test_nearer_of_two_overlapping_particles_wins(device, near_first):
    maps = make_maps(device, screen_kw={"nx": 80, "ny": 60, "particle_radius": 0.2})
    eye = np.asarray(camera_config().position)
    far_p = np.array([0.0, 0.0, 0.0])
    near_p = far_p + 0.3 * (eye - far_p) / np.linalg.norm(eye - far_p) + np.array([0.03, 0.0, 0.0])
    x = np.stack([near_p, far_p] if near_first else [far_p, near_p])
    dv = np.array([2.0, 0.5] if near_first else [0.5, 2.0])
    depth, accel, mask = run_splat(maps, x, dv)
    cand, _ = reference_candidates(maps, x)
    near_index = 0 if near_first else 1
    both = np.isfinite(cand[0]) & np.isfinite(cand[1])
    assert both.sum() > 20
    np.testing.assert_array_equal(accel[both], 2.0)
    np.testing.assert_allclose(depth[both], cand[near_index][both], rtol=2e-6, atol=2e-6)
    ref_depth, ref_accel, covered, ambiguous, _ = reference_maps(maps, x, dv)
    ok = ~ambiguous
    np.testing.assert_array_equal(mask[ok], covered[ok])
    np.testing.assert_array_equal(accel[ok & covered], ref_accel[ok & covered])


def random_particles(n, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform([-0.6, -0.4, -0.5], [0.6, 0.4, 0.5], size=(n, 3))
    dv = rng.uniform(0.0, 1.0, size=n)
    return x.astype(np.float32), dv.astype(np.float32)


def test_many_particles_match_reference_and_repeat_bit_identically(device):
    x, dv = random_particles(1500)
    maps = make_maps(device, screen_kw={"particle_radius": 0.05}, capacity=2000)
    first = [a.copy() for a in run_splat(maps, x, dv)]
    second = run_splat(maps, x, dv)
    fresh = run_splat(make_maps(device, screen_kw={"particle_radius": 0.05}, capacity=2000), x, dv)
    for a, b, c in zip(first, second, fresh):
        assert a.tobytes() == b.tobytes() == c.tobytes()
    depth, accel, mask = first
    ref_depth, ref_accel, covered, ambiguous, margin = reference_maps(maps, x, dv)
    ok = ~ambiguous
    assert covered.mean() > 0.2
    np.testing.assert_array_equal(mask[ok], covered[ok])
    c = ok & covered
    np.testing.assert_allclose(depth[c], ref_depth[c], rtol=2e-6, atol=2e-6)
    clear = c & (margin > 1e-4)
    assert clear.sum() > 0.9 * c.sum()
    np.testing.assert_array_equal(accel[clear], ref_accel[clear].astype(np.float32))


def test_only_live_particles_in_front_of_the_camera_are_splatted(device):
    maps = make_maps(device, screen_kw={"particle_radius": 0.1})
    eye = np.asarray(camera_config().position)
    behind = eye + 0.5 * eye / np.linalg.norm(eye)
    live = np.zeros(3)
    dead = 0.5 * eye  # in front of the live particle, but beyond the live count
    depth, accel, mask = run_splat(maps, np.stack([live, behind, dead]), [1.0, 3.0, 5.0], count=2)
    ref_depth, ref_accel, covered, ambiguous, _ = reference_maps(maps, live[None], [1.0])
    ok = ~ambiguous
    np.testing.assert_array_equal(mask[ok], covered[ok])
    np.testing.assert_array_equal(accel[mask > 0], 1.0)
    depth, accel, mask = run_splat(maps, np.stack([live, behind, dead]), [1.0, 3.0, 5.0], count=0)
    assert mask.sum() == 0 and np.all(np.isposinf(depth))


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs CUDA")
def test_cpu_and_cuda_maps_agree():
    x, dv = random_particles(3000, seed=3)
    out = {}
    for device in ("cpu", "cuda:0"):
        maps = make_maps(device, screen_kw={"particle_radius": 0.05}, capacity=3000)
        run_splat(maps, x, dv)
        maps.filter("adaptive")
        out[device] = [a.numpy() for a in (maps.maps.depth, maps.maps.accel, maps.maps.mask, maps.maps.depth_f,
                                           maps.maps.accel_f)]
    cpu, gpu = out["cpu"], out["cuda:0"]
    # CUDA contracts a*b+c into FMAs and the CPU may not: compare exactly away from ties at the ulp level
    _, _, covered, ambiguous, margin = reference_maps(maps, x, dv)
    clear = ~ambiguous & (margin > 1e-4)
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(cpu[2][clear], gpu[2][clear])
    np.testing.assert_array_equal(cpu[1][clear], gpu[1][clear])
    both = (cpu[2] > 0) & (gpu[2] > 0)
    np.testing.assert_allclose(cpu[0][both], gpu[0][both], rtol=1e-6, atol=1e-6)
    if np.array_equal(cpu[1], gpu[1]) and np.array_equal(cpu[2], gpu[2]):
        for a, b in ((cpu[3], gpu[3]), (cpu[4], gpu[4])):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


@wp.kernel
def project_unproject_kernel(P: wp.mat44, Q: wp.mat44, W: float, H: float, x: wp.array[wp.vec3],
                             out: wp.array[wp.vec3]):
    tid = wp.tid()
    p = x[tid]
    c = P @ wp.vec4(p[0], p[1], p[2], 1.0)
    xp = W * (0.5 + 0.5 * c[0] / c[3])
    yp = H * (0.5 + 0.5 * c[1] / c[3])
    out[tid] = unproject_kernels.unproject(Q, W, H, xp, yp, c[2])


def frustum_points(cam, n, seed=1):
    rng = np.random.default_rng(seed)
    ndc = rng.uniform(-1.0, 1.0, size=(n, 2))
    w = np.exp(rng.uniform(np.log(cam.near * 1.01), np.log(cam.far * 0.99), size=n))
    zp = cam.depth_scale * w + cam.depth_offset
    return cam.unproject_points(cam.width * (ndc[:, 0] + 1) / 2, cam.height * (ndc[:, 1] + 1) / 2, zp), w


def test_project_unproject_round_trip(device):
    cam = Camera(camera_config(), screen_config())
    x, w = frustum_points(cam, 2000)
    xp, yp, zp, w2 = cam.project_points(x)
    np.testing.assert_allclose(w2, w, rtol=1e-12)
    scale = np.linalg.norm(x - cam.position, axis=1)
    # float64 reference of Eq 9-10
    back = cam.unproject_points(xp, yp, zp)
    assert np.max(np.linalg.norm(back - x, axis=1) / scale) < 1e-12
    # the Warp function against the float64 reference, on the same float32 inputs
    f32 = [np.asarray(a, dtype=np.float32) for a in (xp, yp, zp)]
    out = wp.zeros(len(x), dtype=wp.vec3, device=device)
    unproject_kernels.unproject_points(cam.Q_wp, cam.width, cam.height,
                                       *(wp.array(a, dtype=float, device=device) for a in f32), out)
    ref = cam.unproject_points(*f32)
    assert np.max(np.linalg.norm(out.numpy() - ref, axis=1) / scale) < 1e-5
    # the whole round trip in float32 on the device
    xs = wp.array(x.astype(np.float32), dtype=wp.vec3, device=device)
    wp.launch(project_unproject_kernel, dim=len(x), inputs=[cam.P_wp, cam.Q_wp, cam.width, cam.height, xs],
              outputs=[out], device=device)
    assert np.max(np.linalg.norm(out.numpy() - x.astype(np.float32), axis=1) / scale) < 1e-5


def reference_filter(accel, depth, mask, kind, alpha=12.0, eta=0.05, max_size=15):
    """NumPy separable masked binomial filter (Eq 6), the two 1D passes of kernels/filter.py."""
    from math import comb

    ny, nx = mask.shape
    max_odd = max_size if max_size % 2 else max_size - 1
    if kind == "binomial":
        size = np.full(mask.shape, 3, dtype=int)
    else:
        a = np.abs(accel.astype(np.float64))
        size = np.where(a > eta, 2 * np.floor(np.minimum(a * alpha, max_odd) / 2).astype(int) + 1, 3)
        size = np.minimum(size, max_odd)
    covered = mask > 0

    def one_pass(a_src, z_src, axis):
        a_out = np.zeros(mask.shape)
        z_out = np.full(mask.shape, np.inf)
        for j, i in zip(*np.nonzero(covered)):
            n = size[j, i]
            half = n // 2
            sw = sa = sz = 0.0
            for m in range(n):
                ii, jj = (i + m - half, j) if axis == 0 else (i, j + m - half)
                if 0 <= ii < nx and 0 <= jj < ny and covered[jj, ii]:
                    wgt = comb(n - 1, m)
                    sw += wgt
                    sa += wgt * a_src[jj, ii]
                    sz += wgt * z_src[jj, ii]
            a_out[j, i] = sa / sw
            z_out[j, i] = sz / sw
        return a_out, z_out

    a1, z1 = one_pass(accel.astype(np.float64), depth.astype(np.float64), 0)
    return one_pass(a1, z1, 1)


def set_maps(maps, depth, accel, mask, field="raw"):
    m = maps.maps
    if field == "raw":
        m.depth.assign(depth.astype(np.float32))
        m.accel.assign(accel.astype(np.float32))
    else:
        m.depth_f.assign(depth.astype(np.float32))
        m.accel_f.assign(accel.astype(np.float32))
    m.mask.assign(mask.astype(np.float32))


def random_maps(shape, seed=0, coverage=0.7):
    rng = np.random.default_rng(seed)
    mask = (rng.random(shape) < coverage).astype(np.float32)
    accel = np.where(mask > 0, rng.uniform(0.0, 1.4, size=shape), 0.0).astype(np.float32)
    depth = np.where(mask > 0, rng.uniform(2.0, 3.0, size=shape), np.inf).astype(np.float32)
    return depth, accel, mask


@pytest.mark.parametrize("kind", ["binomial", "adaptive"])
def test_filter_leaves_constant_maps_unchanged_and_uncovered_nodes_empty(device, kind):
    maps = make_maps(device, screen_kw={"nx": 24, "ny": 18})
    depth, accel, mask = random_maps((18, 24), seed=2, coverage=0.6)
    accel_const = np.where(mask > 0, 0.6, 0.0)  # n* = 7 for the adaptive filter
    depth_const = np.where(mask > 0, 2.5, np.inf)
    for d, z in ((accel_const, depth_const), (accel, depth_const)):
        set_maps(maps, z, d, mask)
        maps.filter(kind)
        a_f, z_f = maps.maps.accel_f.numpy(), maps.maps.depth_f.numpy()
        c = mask > 0
        np.testing.assert_allclose(z_f[c], 2.5, rtol=1e-6)
        if d is accel_const:
            np.testing.assert_allclose(a_f[c], 0.6, rtol=1e-6)
        assert np.all(a_f[~c] == 0.0) and np.all(np.isposinf(z_f[~c]))
        np.testing.assert_array_equal(maps.maps.mask.numpy(), mask)


@pytest.mark.parametrize("kind", ["binomial", "adaptive"])
def test_filter_is_the_masked_weighted_average(device, kind):
    maps = make_maps(device, screen_kw={"nx": 24, "ny": 18, "max_size": 10})
    depth, accel, mask = random_maps((18, 24), seed=5)
    set_maps(maps, depth, accel, mask)
    maps.filter(kind)
    ref_a, ref_z = reference_filter(accel, depth, mask, kind, max_size=10)
    c = mask > 0
    np.testing.assert_allclose(maps.maps.accel_f.numpy()[c], ref_a[c], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(maps.maps.depth_f.numpy()[c], ref_z[c], rtol=1e-6)
    if kind == "adaptive":
        sizes = 2 * np.floor(np.minimum(np.abs(accel) * 12.0, 9) / 2) + 1
        assert len(np.unique(sizes[c & (accel > 0.05)])) >= 4  # several sizes really used


def test_filter_none_copies(device):
    maps = make_maps(device, screen_kw={"nx": 24, "ny": 18})
    depth, accel, mask = random_maps((18, 24), seed=7)
    set_maps(maps, depth, accel, mask)
    maps.filter("none")
    np.testing.assert_array_equal(maps.maps.accel_f.numpy(), accel)
    np.testing.assert_array_equal(maps.maps.depth_f.numpy(), depth)
    with pytest.raises(ValueError):
        maps.filter("network")


@pytest.mark.parametrize("place", ["centre", "corner", "back"])
def test_sphere_curvature_is_one_over_radius(device, place):
    screen_kw = {"nx": 64, "ny": 48, "spacing": 2.0}
    cam_kw = {"position": (0.0, 0.0, 3.0), "look_at": (0.0, 0.0, 0.0), "fov_deg": 45.0}
    maps = make_maps(device, cam_kw=cam_kw, screen_kw=screen_kw)
    cam = maps.camera
    radius = 0.4
    centre = {"centre": (0.0, 0.0, 0.0), "corner": (0.55, 0.35, 0.0), "back": (0.0, 0.0, 0.0)}[place]
    zp, hit, points = sphere_depth_map(cam, centre, radius, back=place == "back")
    set_maps(maps, zp, np.zeros_like(zp), hit.astype(np.float32), field="filtered")
    maps.curvature()
    f = maps.maps.curvature.numpy()
    # the centre region: surface points whose normal is within ~30 degrees of the direction to the camera
    normal = (points - np.asarray(centre)) / radius
    to_eye = cam.position - points
    cos = np.sum(normal * to_eye, axis=-1) / np.linalg.norm(to_eye, axis=-1)
    region = hit & (np.abs(cos) > np.cos(np.radians(30.0)))
    assert region.sum() > 40
    expected = -1.0 / radius if place == "back" else 1.0 / radius
    np.testing.assert_allclose(f[region], expected, rtol=0.05)
    assert np.all(f[~hit] == 0.0)


def test_plane_has_zero_curvature_and_flow_keeps_it(device):
    cam_kw = {"position": (0.0, 1.0, 3.0), "look_at": (0.0, 0.0, 0.0)}
    for flow in (0, 5):
        maps = make_maps(device, cam_kw=cam_kw, screen_kw={"nx": 40, "ny": 30}, flow_iterations=flow)
        cam = maps.camera
        zp, hit, _ = sphere_depth_map(cam, (0.0, -1000.0, 0.0), 1000.0)  # the plane y = 0, to within 1e-3 1/m
        set_maps(maps, zp, np.zeros_like(zp), hit.astype(np.float32), field="filtered")
        maps.curvature()
        f = maps.maps.curvature.numpy()
        assert hit.mean() > 0.5
        assert np.max(np.abs(f[hit])) < 0.02


def test_curvature_flow_smooths_noise(device):
    cam_kw = {"position": (0.0, 0.0, 3.0), "look_at": (0.0, 0.0, 0.0), "fov_deg": 45.0}
    screen_kw = {"nx": 64, "ny": 48}
    base = make_maps(device, cam_kw=cam_kw, screen_kw=screen_kw)
    zp, hit, points = sphere_depth_map(base.camera, (0.0, 0.0, 0.0), 0.5)
    rng = np.random.default_rng(0)
    noisy = np.where(hit, zp + rng.normal(0.0, 2e-4, zp.shape), np.inf)
    inner = hit & (np.hypot(points[..., 0], points[..., 1]) < 0.3)
    noise = []
    for flow in (0, 20):
        f = {}
        for name, z in (("clean", zp), ("noisy", noisy)):
            maps = make_maps(device, cam_kw=cam_kw, screen_kw=screen_kw, flow_iterations=flow)
            set_maps(maps, z, np.zeros_like(zp), hit.astype(np.float32), field="filtered")
            maps.curvature()
            f[name] = maps.maps.curvature.numpy()
            np.testing.assert_array_equal(maps.maps.depth_f.numpy(), z.astype(np.float32))  # Z* unchanged
        noise.append(np.std((f["noisy"] - f["clean"])[inner]))
        np.testing.assert_allclose(np.mean(f["clean"][inner]), 2.0, rtol=0.02)
    assert noise[1] < 0.3 * noise[0]


def test_splat_filter_curvature_pipeline_runs_without_readback(device):
    x, dv = random_particles(800, seed=11)
    maps = make_maps(device, screen_kw={"particle_radius": 0.06}, capacity=1000, flow_iterations=2)
    px = wp.array(x, dtype=wp.vec3, device=device)
    pdv = wp.array(dv, dtype=float, device=device)
    pc = wp.array([800], dtype=wp.int32, device=device)
    maps.project(px, pdv, pc)
    maps.filter("adaptive")
    maps.curvature()
    ch = maps.channels()
    assert set(ch) == {"Z", "D", "Zstar", "Dstar", "F", "C", "M"}
    c = ch["M"] > 0
    assert np.all(np.isfinite(ch["F"])) and np.all(np.isfinite(ch["Zstar"][c]))
    assert np.all(ch["F"][~c] == 0.0)
