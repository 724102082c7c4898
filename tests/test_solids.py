"""Solids: signed distances, motions, cell marking, boundary faces, push-out, OBJ reading."""
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest
import warp as wp

from foam_warp.kernels import boundary, common, motion
from foam_warp.sim.grid import Grid
from foam_warp.sim.obj import ObjError, read_obj
from foam_warp.sim.motion import quat_from_axis_angle, quat_rotate, quat_to_matrix
from foam_warp.sim.solids import SolidSet, is_closed_oriented, signed_volume

MESHES = Path(__file__).resolve().parents[1] / "scenes" / "meshes"
SCENES = MESHES.parent
GRID = Grid.from_domain((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 16)


def np_box(p, half):
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def np_cylinder(p, r, h):
    a = np.hypot(p[:, 0], p[:, 2]) - r
    b = np.abs(p[:, 1]) - h
    return np.minimum(np.maximum(a, b), 0.0) + np.hypot(np.maximum(a, 0.0), np.maximum(b, 0.0))


def np_sdf(kind, x):
    """World-space NumPy references for the solids of ``shape_cases``."""
    if kind == "box":
        return np_box(x - [0.5, 0.45, 0.55], np.array([0.2, 0.1, 0.15]))
    if kind == "sphere":
        return np.linalg.norm(x - [0.4, 0.5, 0.6], axis=1) - 0.22
    # cylinder along world x: its local y is world x
    p = (x - [0.5, 0.5, 0.5])[:, [1, 0, 2]]
    return np_cylinder(p, 0.15, 0.25)


def shape_cases():
    return {
        "box": NS(name="box", shape="box", center=(0.5, 0.45, 0.55), size=(0.4, 0.2, 0.3)),
        "sphere": NS(name="sphere", shape="sphere", center=(0.4, 0.5, 0.6), radius=0.22),
        "cylinder": NS(name="cyl", shape="cylinder", center=(0.5, 0.5, 0.5), radius=0.15, height=0.5, axis=(1.0, 0.0, 0.0)),
    }


def random_points(n, seed=0, lo=0.0, hi=1.0):
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 3))


@pytest.mark.parametrize("kind", ["box", "sphere", "cylinder"])
def test_analytic_sdf_matches_numpy(device, kind):
    solids = SolidSet([shape_cases()[kind]], GRID, device)
    x = random_points(2000)
    phi, normal, vel = solids.query(x, 0.0)
    ref = np_sdf(kind, x)
    np.testing.assert_allclose(phi, ref, atol=2e-6)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-5)
    # The normal is the gradient: moving along it raises the exact distance at unit rate.
    eps = 1e-4
    rate = (np_sdf(kind, x + eps * normal) - ref) / eps
    np.testing.assert_allclose(rate, 1.0, atol=2e-3)
    np.testing.assert_array_equal(vel, 0.0)


def test_mesh_cube_matches_box(device):
    solids = SolidSet([NS(name="cube", shape="mesh", center=(0.5, 0.5, 0.5), path="meshes/cube.obj", scale=0.4)],
                      GRID, device, scene_dir=SCENES)
    x = random_points(3000, seed=1)
    phi, normal, _ = solids.query(x, 0.0)
    ref = np_box(x - 0.5, np.full(3, 0.2))
    np.testing.assert_array_equal(phi < 0, ref < 0)
    np.testing.assert_allclose(phi, ref, atol=1e-5)
    rate = (np_box(x + 1e-4 * normal - 0.5, np.full(3, 0.2)) - ref) / 1e-4
    np.testing.assert_allclose(rate, 1.0, atol=2e-3)


def test_mesh_sign_inverted_and_open(device, tmp_path):
    """A cube written inside out still has its inside inside; a cube with a face missing falls
    back to the winding number and keeps its centre inside."""
    obj = read_obj(MESHES / "cube.obj")
    lines = [f"v {p[0]} {p[1]} {p[2]}" for p in obj.points]
    faces = obj.face_vertex_indices.reshape(-1, 4) + 1
    (tmp_path / "inverted.obj").write_text("\n".join(lines + [f"f {' '.join(map(str, f[::-1]))}" for f in faces]))
    (tmp_path / "open.obj").write_text("\n".join(lines + [f"f {' '.join(map(str, f))}" for f in faces[1:]]))
    x = random_points(2000, seed=2, lo=-0.6, hi=0.6)
    ref = np_box(x, np.full(3, 0.5))
    inverted = SolidSet([NS(name="inv", shape="mesh", center=(0, 0, 0), path="inverted.obj")], GRID, device, tmp_path)
    phi, _, _ = inverted.query(x, 0.0)
    np.testing.assert_array_equal(phi < 0, ref < 0)
    np.testing.assert_allclose(phi, ref, atol=1e-5)
    opened = SolidSet([NS(name="open", shape="mesh", center=(0, 0, 0), path="open.obj")], GRID, device, tmp_path)
    assert opened.params.mesh_sign.numpy()[0] == boundary.MESH_SIGN_WINDING
    phi, _, _ = opened.query(np.array([[0.0, 0.0, 0.0], [0.1, 0.2, -0.3], [0.0, 2.0, 0.0], [0.9, 0.0, 0.0]]), 0.0)
    assert phi[0] < 0 and phi[1] < 0 and phi[2] > 0 and phi[3] > 0


def test_mesh_tetrahedron_and_u_channel_sign(device):
    solids = SolidSet([NS(name="tet", shape="mesh", center=(0, 0, 0), path="meshes/tetrahedron.obj")], GRID, device, SCENES)
    x = random_points(2000, seed=3, lo=-0.6, hi=0.6)
    phi, _, _ = solids.query(x, 0.0)
    # The four face planes of the tetrahedron with vertices (1,1,1), (-1,-1,1), (-1,1,-1), (1,-1,-1) / 2.
    planes = np.array([[1, 1, -1], [-1, 1, 1], [1, -1, 1], [-1, -1, -1]], np.float64) / np.sqrt(3.0)
    inside = np.all(x @ planes.T < 0.5 / np.sqrt(3.0), axis=1)
    np.testing.assert_array_equal(phi < 0, inside)
    u = SolidSet([NS(name="u", shape="mesh", center=(0, 0, 0), path="meshes/u_channel.obj")], GRID, device, SCENES)
    # Mid-planes of the walls are inside, the corridor's centre line (equidistant from two walls) is not.
    xs, ys = np.meshgrid(np.arange(-0.495, 0.2, 0.01), np.arange(0.005, 0.3, 0.01), indexing="ij")

    def line(z):
        return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)

    wall = np.concatenate([line(0.24), line(-0.24), line(0.0), [[0.49, 0.1, 0.0]]])
    corridor = np.concatenate([line(0.12), line(-0.12), [[0.35, 0.1, 0.0], [0.0, 0.35, 0.24], [-0.6, 0.1, 0.24]]])
    phi, _, _ = u.query(wall, 0.0)
    assert np.all(phi < 0)
    phi, _, _ = u.query(corridor, 0.0)
    assert np.all(phi > 0)


def test_tessellations_closed_outward():
    solids = SolidSet(list(shape_cases().values()), GRID, "cpu")
    volumes = [0.4 * 0.2 * 0.3, 4.0 / 3.0 * np.pi * 0.22**3, np.pi * 0.15**2 * 0.5]
    for i, expected in enumerate(volumes):
        points, counts, indices = solids.mesh(i)
        start, tris = 0, []
        for n in counts:
            f = indices[start : start + n]
            tris += [(f[0], f[k], f[k + 1]) for k in range(1, n - 1)]
            start += n
        tris = np.array(tris)
        assert is_closed_oriented(tris)
        assert signed_volume(points.astype(np.float64), tris) == pytest.approx(expected, rel=0.05)


def motion_cases():
    return [
        NS(name="rot", shape="box", center=(0.5, 0.3, 0.5), size=(0.1, 0.5, 0.4),
           motion=NS(type="rotate", axis=(0.0, 1.0, 0.0), pivot=(0.75, 0.3, 0.5), angular_velocity=2.0)),
        NS(name="tr", shape="sphere", center=(0.2, 0.2, 0.2), radius=0.1,
           motion=NS(type="translate", velocity=(0.3, -0.1, 0.2))),
        NS(name="key", shape="cylinder", center=(0.5, 0.5, 0.5), radius=0.1, height=0.3, axis=(0.0, 0.0, 1.0),
           motion=NS(type="keyframes", keyframes=[
               NS(time=0.0, position=(0.5, 0.5, 0.5), rotation_deg=(0.0, 0.0, 0.0)),
               NS(time=1.0, position=(0.7, 0.5, 0.4), rotation_deg=(0.0, 90.0, 0.0)),
               dict(time=2.0, position=(0.7, 0.8, 0.4), rotation_deg=(30.0, 90.0, 10.0)),
           ])),
        NS(name="still", shape="box", center=(0.8, 0.8, 0.8), size=(0.1, 0.1, 0.1), motion=None),
    ]


def device_matrices(solids, t):
    pose = wp.empty(solids.count, dtype=wp.transform, device=solids.device)
    motion.evaluate_poses(solids.params.motion, t, pose)
    out = []
    for tf in pose.numpy():
        m = np.eye(4)
        m[:3, :3] = quat_to_matrix(tf[3:])
        m[:3, 3] = tf[:3]
        out.append(m)
    return out


def test_host_and_device_poses_agree(device):
    solids = SolidSet(motion_cases(), GRID, device)
    for t in [-0.5, 0.0, 0.37, 1.0, 1.61, 2.0, 3.5]:
        for i, m in enumerate(device_matrices(solids, t)):
            np.testing.assert_allclose(m, solids.transform_at(i, t), atol=2e-6)


def test_rotate_motion_formula_and_velocity(device):
    solids = SolidSet(motion_cases()[:1], GRID, device)
    pivot, center, omega = np.array([0.75, 0.3, 0.5]), np.array([0.5, 0.3, 0.5]), 2.0
    for t in [0.0, 0.4, 1.3]:
        m = solids.transform_at(0, t)
        c, s = np.cos(omega * t), np.sin(omega * t)
        rot_y = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        np.testing.assert_allclose(m[:3, :3], rot_y, atol=1e-12)
        np.testing.assert_allclose(m[:3, 3], pivot + rot_y @ (center - pivot), atol=1e-12)
        x = random_points(200, seed=4)
        _, _, vel = solids.query(x, t)
        np.testing.assert_allclose(vel, np.cross([0.0, omega, 0.0], x - pivot), atol=1e-5)


def test_keyframes_interpolate_and_hold(device):
    solids = SolidSet(motion_cases()[2:3], GRID, device)
    rest = quat_to_matrix(np.array([np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]))  # local y onto z
    m = solids.transform_at(0, 0.5)
    np.testing.assert_allclose(m[:3, 3], [0.6, 0.5, 0.45], atol=1e-12)
    np.testing.assert_allclose(m[:3, :3], quat_to_matrix(quat_from_axis_angle([0, 1, 0], np.pi / 4)) @ rest, atol=1e-12)
    np.testing.assert_allclose(solids.transform_at(0, -1.0), solids.transform_at(0, 0.0), atol=1e-12)
    np.testing.assert_allclose(solids.transform_at(0, 9.0), solids.transform_at(0, 2.0), atol=1e-12)
    # Velocity of a point fixed in the body = time derivative of its world position.
    local = np.array([0.05, 0.1, -0.02])
    for t in [0.3, 1.4]:
        h = 1e-5
        xp = solids.transform_at(0, t + h) @ np.append(local, 1.0)
        xm = solids.transform_at(0, t - h) @ np.append(local, 1.0)
        x = solids.transform_at(0, t) @ np.append(local, 1.0)
        expected = (xp - xm)[:3] / (2 * h)
        vel = boundary_velocity(solids, t, x[:3])
        np.testing.assert_allclose(vel, expected, atol=1e-4)
        np.testing.assert_allclose(solids.motions[0].velocity_at(t, x[:3]), expected, atol=1e-6)
    assert np.all(boundary_velocity(solids, 2.5, [0.5, 0.5, 0.5]) == 0.0)


def boundary_velocity(solids, t, x):
    """Velocity of the (single) solid of ``solids`` at ``x``."""
    return solids.query(np.asarray([x]), t)[2][0]


def boundary_configs():
    return [
        NS(name="rot", shape="box", center=(0.3, 0.35, 0.5), size=(0.25, 0.3, 0.35),
           motion=NS(type="rotate", axis=(0.0, 0.0, 1.0), pivot=(0.3, 0.4, 0.5), angular_velocity=1.5)),
        NS(name="tr", shape="sphere", center=(0.7, 0.6, 0.5), radius=0.17, motion=NS(type="translate", velocity=(0.3, -0.2, 0.1))),
    ]


def boundary_scene(device, configs=None):
    return SolidSet(configs or boundary_configs(), Grid.from_domain((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 10), device)


def test_mark_cells_and_boundary_faces(device):
    solids = boundary_scene(device)
    grid, t = solids.grid, 0.2
    sim_time = wp.array([t], dtype=float, device=device)
    rng = np.random.default_rng(5)
    start = rng.integers(0, 2, size=grid.shape).astype(np.int32)
    cell_type = wp.array(start, dtype=wp.int32, device=device)
    solids.mark_cells(sim_time, cell_type)
    centres = (np.argwhere(np.ones(grid.shape, bool)) + 0.5) * grid.dx
    phi, _, _ = solids.query(centres, t)
    inside = (phi < 0).reshape(grid.shape)
    got = cell_type.numpy()
    assert inside.sum() > 20
    np.testing.assert_array_equal(got[inside], common.SOLID)
    np.testing.assert_array_equal(got[~inside], start[~inside])

    shapes = [grid.u_shape, grid.v_shape, grid.w_shape]
    before = [rng.normal(size=s).astype(np.float32) for s in shapes]
    faces = [wp.array(b, dtype=float, device=device) for b in before]
    solids.set_boundary_faces(sim_time, cell_type, *faces)
    pivot = np.array([0.3, 0.4, 0.5])
    box_only, sphere_only = (boundary_scene(device, [c]) for c in boundary_configs())
    for axis, (face, old) in enumerate(zip(faces, before)):
        face = face.numpy()
        idx = np.argwhere(np.ones(face.shape, bool))
        m = idx[:, axis]
        wall = (m == 0) | (m == grid.shape[axis])
        e = np.eye(3, dtype=int)[axis]
        lo = np.clip(idx - e, 0, None)
        hi = np.minimum(idx, np.array(grid.shape) - 1)
        solid = ~wall & ((got[tuple(lo.T)] == common.SOLID) | (got[tuple(hi.T)] == common.SOLID))
        x = (idx + 0.5 - 0.5 * e) * grid.dx
        # Each solid face takes the velocity of the solid nearest to it.
        near_box = box_only.query(x, t)[0] < sphere_only.query(x, t)[0]
        expected = np.where(near_box, np.cross([0.0, 0.0, 1.5], x - pivot)[:, axis], [0.3, -0.2, 0.1][axis])
        flat, old = face.reshape(-1), old.reshape(-1)
        assert solid.sum() > 10
        np.testing.assert_array_equal(flat[wall], 0.0)
        np.testing.assert_allclose(flat[solid], expected[solid], atol=1e-5)
        np.testing.assert_array_equal(flat[~wall & ~solid], old[~wall & ~solid])


def test_push_out(device):
    solids = boundary_scene(device)
    t = 0.3
    rng = np.random.default_rng(6)
    n = 6000
    x0 = rng.uniform(-0.05, 1.05, size=(n, 3)).astype(np.float32)
    v0 = rng.normal(size=(n, 3)).astype(np.float32)
    capacity = n + 100
    x = wp.array(np.concatenate([x0, np.full((100, 3), 5.0, np.float32)]), dtype=wp.vec3, device=device)
    v = wp.array(np.concatenate([v0, np.zeros((100, 3), np.float32)]), dtype=wp.vec3, device=device)
    count = wp.array([n], dtype=wp.int32, device=device)
    phi0, n0, vs0 = solids.query(x0, t)
    solids.push_out(wp.array([t], dtype=float, device=device), x, v, count)
    x1, v1 = x.numpy(), v.numpy()
    np.testing.assert_array_equal(x1[n:], 5.0)  # beyond the live count: untouched
    x1, v1 = x1[:n], v1[:n]
    assert x.shape[0] == capacity
    phi1, n1, vs1 = solids.query(x1, t)
    assert (phi0 < 0).sum() > 150
    assert phi1.min() >= solids.margin - 1e-5
    wm = solids.wall_margin
    assert np.all(x1 >= wm * 0.999) and np.all(x1 <= 1.0 - wm * 0.999)
    untouched = (phi0 > solids.margin + 1e-4) & np.all((x0 > wm) & (x0 < 1.0 - wm), axis=1)
    np.testing.assert_array_equal(x1[untouched], x0[untouched])
    np.testing.assert_array_equal(v1[untouched], v0[untouched])
    # No velocity into the solid relative to it, for particles pushed off an inside point (away from walls).
    pushed = (phi0 < 0) & np.all((x1 > 0.01) & (x1 < 0.99), axis=1)
    rel = np.einsum("ij,ij->i", v1[pushed] - vs0[pushed], n0[pushed])
    assert pushed.sum() > 100 and rel.min() >= -1e-4
    # At the walls: no outward velocity.
    for a in range(3):
        assert np.all(v1[x1[:, a] <= wm * 1.001, a] >= 0.0)
        assert np.all(v1[x1[:, a] >= 1.0 - wm * 1.001, a] <= 0.0)


def test_push_out_without_solids_clamps_domain(device):
    solids = SolidSet([], GRID, device)
    x = wp.array([[-0.2, 0.5, 1.3], [0.5, 0.5, 0.5]], dtype=wp.vec3, device=device)
    v = wp.array([[-1.0, 2.0, 3.0], [1.0, 1.0, 1.0]], dtype=wp.vec3, device=device)
    solids.push_out(wp.zeros(1, dtype=float, device=device), x, v, wp.array([2], dtype=wp.int32, device=device))
    wm = solids.wall_margin
    np.testing.assert_allclose(x.numpy(), [[wm, 0.5, 1.0 - wm], [0.5, 0.5, 0.5]], atol=1e-7)
    np.testing.assert_array_equal(v.numpy(), [[0.0, 2.0, 0.0], [1.0, 1.0, 1.0]])


def test_obj_reader(tmp_path):
    cube = read_obj(MESHES / "cube.obj")
    assert cube.points.shape == (8, 3) and len(cube.face_vertex_counts) == 6
    assert cube.triangles().shape == (12, 3)
    tet = read_obj(MESHES / "tetrahedron.obj")
    np.testing.assert_array_equal(tet.triangles(), [[0, 1, 3], [0, 3, 2], [0, 2, 1], [1, 2, 3]])
    assert is_closed_oriented(tet.triangles()) and signed_volume(tet.points, tet.triangles()) == pytest.approx(1 / 3)
    bad = {
        "v 0 0\n": (1, "3 coordinates"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n": (4, "out of range"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\n\n# c\nf 1 2 0\n": (6, "index 0"),
        "v 0 0 0\nv 1 0 0\nf -1 -2 -3\n": (3, "relative"),
        "v 0 0 x\n": (1, "not numbers"),
        "v 0 0 nan\n": (1, "finite"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n": (4, "at least 3"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 a 3\n": (4, "not an integer"),
        "v 0 0 0\n": (0, "no faces"),
    }
    for k, (text, (line, reason)) in enumerate(bad.items()):
        path = tmp_path / f"bad{k}.obj"
        path.write_text(text)
        with pytest.raises(ObjError) as err:
            read_obj(path)
        assert err.value.line == line and reason in err.value.reason and str(path) in str(err.value)
    with pytest.raises(ObjError, match="cannot read"):
        read_obj(tmp_path / "missing.obj")


def test_quat_helpers_rotate_like_matrices():
    q = quat_from_axis_angle(np.array([1.0, 2.0, 2.0]) / 3.0, 0.7)
    v = np.array([0.3, -0.4, 0.5])
    np.testing.assert_allclose(quat_rotate(q, v), quat_to_matrix(q) @ v)
    np.testing.assert_allclose(quat_to_matrix(q) @ quat_to_matrix(q).T, np.eye(3), atol=1e-12)
