"""Kinematic solids: signed distances, cell marking, boundary faces and push-out.

Every solid is a shape in its own local frame placed in the world by the rigid pose that
its motion gives at time ``t`` (seconds; ``kernels/motion.py``).

Signed distances (negative inside) in the local frame: box (exact, half extents), sphere,
capped cylinder along local y, and triangle meshes (``wp.Mesh``; the sign comes from a vote
of three axis-aligned rays for closed meshes, or from the generalised winding number of
Barill et al. 2018 for meshes that are not closed; the angle-weighted pseudo normal of
``mesh_query_point_sign_normal`` gives wrong signs at points equidistant from two walls,
such as the middle of a corridor). The solids' union is the
minimum distance; its velocity is the rigid velocity ``v + omega x (x - c)`` of the
nearest solid. Boundary conditions follow Bridson, "Fluid Simulation for Computer
Graphics" (2nd ed., ch. 5): solid faces carry the solid's normal velocity.
"""
import warp as wp

from . import common
from .motion import MotionParams, motion_pose, motion_velocity

wp.set_module_options({"enable_backward": False})

SHAPE_BOX = wp.constant(0)
SHAPE_SPHERE = wp.constant(1)
SHAPE_CYLINDER = wp.constant(2)
SHAPE_MESH = wp.constant(3)

MESH_SIGN_RAYS = wp.constant(0)
MESH_SIGN_WINDING = wp.constant(1)

FAR = wp.constant(1.0e10)


@wp.struct
class SolidParams:
    """N kinematic solids.

    count: N; shape: (N,) SHAPE_* code; size: (N,) box half extents / (radius, 0, 0) for a sphere /
    (radius, half height, 0) for a cylinder along local y, m; mesh: (N,) wp.Mesh id (0 if none);
    mesh_sign: (N,) MESH_SIGN_*; reach: (N,) mesh query distance (>= the mesh's diameter), m;
    motion: the solids' rigid motions.
    """

    count: int
    shape: wp.array[wp.int32]
    size: wp.array[wp.vec3]
    mesh: wp.array[wp.uint64]
    mesh_sign: wp.array[wp.int32]
    reach: wp.array[float]
    motion: MotionParams


@wp.func
def sdf_box(h: wp.vec3, p: wp.vec3):
    """Exact signed distance and outward unit normal of a box of half extents ``h`` at ``p``."""
    q = wp.vec3(wp.abs(p[0]) - h[0], wp.abs(p[1]) - h[1], wp.abs(p[2]) - h[2])
    sg = wp.vec3(wp.where(p[0] < 0.0, -1.0, 1.0), wp.where(p[1] < 0.0, -1.0, 1.0), wp.where(p[2] < 0.0, -1.0, 1.0))
    qmax = wp.max(q[0], wp.max(q[1], q[2]))
    if qmax > 0.0:
        o = wp.vec3(wp.max(q[0], 0.0), wp.max(q[1], 0.0), wp.max(q[2], 0.0))
        d = wp.length(o)
        return d, wp.cw_mul(o / d, sg)
    n = wp.vec3(0.0, 0.0, 0.0)
    if q[0] == qmax:
        n = wp.vec3(sg[0], 0.0, 0.0)
    elif q[1] == qmax:
        n = wp.vec3(0.0, sg[1], 0.0)
    else:
        n = wp.vec3(0.0, 0.0, sg[2])
    return qmax, n


@wp.func
def sdf_sphere(r: float, p: wp.vec3):
    """Signed distance and outward normal of a sphere of radius ``r`` centred at the origin."""
    d = wp.length(p)
    n = wp.vec3(0.0, 1.0, 0.0)
    if d > 0.0:
        n = p / d
    return d - r, n


@wp.func
def sdf_cylinder(r: float, h: float, p: wp.vec3):
    """Exact signed distance and outward normal of a capped cylinder of radius ``r`` and
    half height ``h`` along local y."""
    rho = wp.sqrt(p[0] * p[0] + p[2] * p[2])
    radial = wp.vec3(1.0, 0.0, 0.0)
    if rho > 0.0:
        radial = wp.vec3(p[0] / rho, 0.0, p[2] / rho)
    sy = wp.where(p[1] < 0.0, -1.0, 1.0)
    a = rho - r
    b = wp.abs(p[1]) - h
    if a > 0.0 or b > 0.0:
        oa = wp.max(a, 0.0)
        ob = wp.max(b, 0.0)
        d = wp.sqrt(oa * oa + ob * ob)
        return d, (radial * oa + wp.vec3(0.0, sy * ob, 0.0)) / d
    if a > b:
        return a, radial
    return b, wp.vec3(0.0, sy, 0.0)


@wp.func
def sdf_mesh(mesh: wp.uint64, sign_mode: int, reach: float, p: wp.vec3):
    """Signed distance and outward normal of a closed triangle mesh at ``p`` (local frame).
    Farther than ``reach`` from every triangle the distance ``reach`` (a lower bound) is returned."""
    if sign_mode == MESH_SIGN_WINDING:
        q = wp.mesh_query_point_sign_winding_number(mesh, p, reach)
    else:
        q = wp.mesh_query_point(mesh, p, reach)
    if not q.result:
        return reach, wp.vec3(0.0, 1.0, 0.0)
    c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
    diff = p - c
    d = wp.length(diff)
    sgn = wp.where(q.sign < 0.0, -1.0, 1.0)
    n = wp.mesh_eval_face_normal(mesh, q.face)
    if d > 1.0e-7:
        n = diff * (sgn / d)
    return sgn * d, n


@wp.func
def solid_local_sdf(params: SolidParams, s: int, p: wp.vec3):
    """Signed distance (m) and outward normal of solid ``s`` at local point ``p``."""
    shape = params.shape[s]
    size = params.size[s]
    if shape == SHAPE_BOX:
        return sdf_box(size, p)
    elif shape == SHAPE_SPHERE:
        return sdf_sphere(size[0], p)
    elif shape == SHAPE_CYLINDER:
        return sdf_cylinder(size[0], size[1], p)
    return sdf_mesh(params.mesh[s], params.mesh_sign[s], params.reach[s], p)


@wp.func
def solids_query(params: SolidParams, t: float, x: wp.vec3):
    """Signed distance (m, < 0 inside), outward world normal and velocity (m/s) of the union of
    all solids at world point ``x`` and time ``t``. With no solids: (FAR, 0, 0)."""
    best_phi = float(FAR)
    best_n = wp.vec3(0.0)
    best = int(-1)
    for s in range(params.count):
        pose = motion_pose(params.motion, s, t)
        p = wp.transform_point(wp.transform_inverse(pose), x)
        phi, n = solid_local_sdf(params, s, p)
        if phi < best_phi:
            best_phi = phi
            best_n = wp.transform_vector(pose, n)
            best = s
    vel = wp.vec3(0.0)
    if best >= 0:
        vel = motion_velocity(params.motion, best, t, x)
    return best_phi, best_n, vel


@wp.kernel
def query_points_kernel(
    params: SolidParams,
    t: float,
    x: wp.array[wp.vec3],
    phi: wp.array[float],
    normal: wp.array[wp.vec3],
    velocity: wp.array[wp.vec3],
):
    tid = wp.tid()
    d, n, v = solids_query(params, t, x[tid])
    phi[tid] = d
    normal[tid] = n
    velocity[tid] = v


def query_points(params: SolidParams, t: float, x, phi, normal, velocity):
    """phi, normal, velocity of the solids' union at points ``x`` (host time ``t``)."""
    if x.shape[0] == 0:
        return
    wp.launch(query_points_kernel, dim=x.shape[0], inputs=[params, t, x], outputs=[phi, normal, velocity], device=x.device)


@wp.kernel
def mark_solid_cells_kernel(
    params: SolidParams,
    sim_time: wp.array[float],
    lower: wp.vec3,
    dx: float,
    cell_type: wp.array3d[wp.int32],
):
    i, j, k = wp.tid()
    x = lower + dx * wp.vec3(float(i) + 0.5, float(j) + 0.5, float(k) + 0.5)
    phi, n, v = solids_query(params, sim_time[0], x)
    if phi < 0.0:
        cell_type[i, j, k] = common.SOLID


def mark_solid_cells(params: SolidParams, sim_time, lower, dx: float, cell_type):
    """Cells whose centre lies inside a solid at ``sim_time[0]`` become SOLID; others are left as they are."""
    if params.count == 0:
        return
    wp.launch(
        mark_solid_cells_kernel,
        dim=cell_type.shape,
        inputs=[params, sim_time, wp.vec3(lower), float(dx)],
        outputs=[cell_type],
        device=cell_type.device,
    )


@wp.kernel
def set_boundary_faces_kernel(
    params: SolidParams,
    sim_time: wp.array[float],
    lower: wp.vec3,
    dx: float,
    cell_type: wp.array3d[wp.int32],
    axis: int,
    face: wp.array3d[float],
):
    i, j, k = wp.tid()
    c = wp.vec3i(i, j, k)
    m = c[axis]
    ncell = cell_type.shape[0]
    if axis == 1:
        ncell = cell_type.shape[1]
    elif axis == 2:
        ncell = cell_type.shape[2]
    if m == 0 or m == ncell:
        face[i, j, k] = 0.0
        return
    e = wp.vec3i(0, 0, 0)
    e[axis] = 1
    left = cell_type[i - e[0], j - e[1], k - e[2]]
    right = cell_type[i, j, k]
    if left == common.SOLID or right == common.SOLID:
        centre = wp.vec3(float(i), float(j), float(k)) + wp.vec3(0.5, 0.5, 0.5)
        centre[axis] = float(m)
        phi, n, vel = solids_query(params, sim_time[0], lower + dx * centre)
        face[i, j, k] = vel[axis]


def set_boundary_faces(params: SolidParams, sim_time, lower, dx: float, cell_type, face_u, face_v, face_w):
    """Domain-wall faces get zero normal velocity; faces with a SOLID cell on either side get the
    normal component of the solid's velocity at the face centre (time ``sim_time[0]``)."""
    for axis, face in enumerate((face_u, face_v, face_w)):
        wp.launch(
            set_boundary_faces_kernel,
            dim=face.shape,
            inputs=[params, sim_time, wp.vec3(lower), float(dx), cell_type, axis],
            outputs=[face],
            device=face.device,
        )


@wp.func
def clamp_into_box(lo: wp.vec3, hi: wp.vec3, x: wp.vec3, v: wp.vec3):
    """Clamp ``x`` into [lo, hi] per axis; on a clamped axis the outward velocity is removed."""
    y = wp.vec3(x)
    u = wp.vec3(v)
    for a in range(3):
        if y[a] < lo[a]:
            y[a] = lo[a]
            u[a] = wp.max(u[a], 0.0)
        if y[a] > hi[a]:
            y[a] = hi[a]
            u[a] = wp.min(u[a], 0.0)
    return y, u


@wp.kernel
def push_out_particles_kernel(
    params: SolidParams,
    sim_time: wp.array[float],
    lower: wp.vec3,
    upper: wp.vec3,
    margin: float,
    count: wp.array[wp.int32],
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
):
    tid = wp.tid()
    if tid >= count[0]:
        return
    t = sim_time[0]
    p, vel = clamp_into_box(lower, upper, x[tid], v[tid])
    phi, n, vs = solids_query(params, t, p)
    # A push along one solid's normal can land in another solid or past a wall: retry a few times.
    it = int(0)
    while phi < margin and it < 4:
        p = p + n * (margin - phi)
        vn = wp.dot(vel - vs, n)
        if vn < 0.0:
            vel = vel - vn * n
        p, vel = clamp_into_box(lower, upper, p, vel)
        phi, n, vs = solids_query(params, t, p)
        it += 1
    x[tid] = p
    v[tid] = vel


def push_out_particles(params: SolidParams, sim_time, lower, upper, margin: float, wall_margin: float, count, x, v):
    """Moves particles ``[0, count[0])`` with solid distance below ``margin`` along the normal to
    distance ``margin``, removes the inward normal part of their velocity relative to the solid,
    and clamps them into the domain [lower + wall_margin, upper - wall_margin] (outward velocity
    on a clamped axis set to zero). Works on any position/velocity arrays (water or foam)."""
    if x.shape[0] == 0:
        return
    lo = wp.vec3(*[float(a) + wall_margin for a in lower])
    hi = wp.vec3(*[float(a) - wall_margin for a in upper])
    wp.launch(
        push_out_particles_kernel,
        dim=x.shape[0],
        inputs=[params, sim_time, lo, hi, float(margin), count],
        outputs=[x, v],
        device=x.device,
    )
