"""Rigid motions of solids and emitters, evaluated on the device at time ``t`` (seconds).

An object's motion gives the rigid pose that places its local frame in the world:

- ``static``: the rest pose;
- ``rotate``: the rest pose turned by ``omega * t`` about ``axis`` through ``pivot``;
- ``translate``: the rest position moved by ``velocity * t``;
- ``keyframes``: piecewise-linear position and slerped rotation between keys (the key
  rotation is applied on top of the rest rotation), held at the first and last keys.

Its velocity at a world point is the rigid velocity ``v + omega x (x - c)``. The host evaluates the
same formulas for the USD transforms (foam_warp/sim/motion.py).
"""
import warp as wp

wp.set_module_options({"enable_backward": False})

MOTION_STATIC = wp.constant(0)
MOTION_ROTATE = wp.constant(1)
MOTION_TRANSLATE = wp.constant(2)
MOTION_KEYFRAMES = wp.constant(3)


@wp.struct
class MotionParams:
    """Rigid motions of N objects (solids or emitters), index ``i`` in ``[0, N)``.

    kind: (N,) MOTION_* code; rest_position: (N,) m; rest_rotation: (N,) unit quaternion (x, y, z, w);
    axis: (N,) unit rotation axis; pivot: (N,) m; angular_velocity: (N,) rad/s; velocity: (N,) m/s;
    key_offset, key_count: (N,) slice of the flattened key tables for object i;
    key_time: (K,) s, increasing per object; key_position: (K,) m; key_rotation: (K,) quaternion.
    """

    kind: wp.array[wp.int32]
    rest_position: wp.array[wp.vec3]
    rest_rotation: wp.array[wp.quat]
    axis: wp.array[wp.vec3]
    pivot: wp.array[wp.vec3]
    angular_velocity: wp.array[float]
    velocity: wp.array[wp.vec3]
    key_offset: wp.array[wp.int32]
    key_count: wp.array[wp.int32]
    key_time: wp.array[float]
    key_position: wp.array[wp.vec3]
    key_rotation: wp.array[wp.quat]


@wp.func
def keyframe_segment(m: MotionParams, i: int, t: float):
    """Index of the key that starts the segment holding ``t`` and the fraction along it
    (clamped to [0, 1]; a single key or a time outside the keys gives a held pose)."""
    off = m.key_offset[i]
    n = m.key_count[i]
    seg = off
    for k in range(n - 1):
        if m.key_time[off + k] <= t:
            seg = off + k
    s = float(0.0)
    if n > 1:
        t0 = m.key_time[seg]
        t1 = m.key_time[seg + 1]
        s = wp.clamp((t - t0) / (t1 - t0), 0.0, 1.0)
    return seg, s


@wp.func
def motion_pose(m: MotionParams, i: int, t: float):
    """World pose of object ``i`` at time ``t``."""
    kind = m.kind[i]
    p = m.rest_position[i]
    q = m.rest_rotation[i]
    if kind == MOTION_ROTATE:
        r = wp.quat_from_axis_angle(m.axis[i], m.angular_velocity[i] * t)
        p = m.pivot[i] + wp.quat_rotate(r, p - m.pivot[i])
        q = r * q
    elif kind == MOTION_TRANSLATE:
        p = p + m.velocity[i] * t
    elif kind == MOTION_KEYFRAMES:
        seg, s = keyframe_segment(m, i, t)
        if m.key_count[i] > 1:
            p = wp.lerp(m.key_position[seg], m.key_position[seg + 1], s)
            q = wp.quat_slerp(m.key_rotation[seg], m.key_rotation[seg + 1], s) * q
        else:
            p = m.key_position[seg]
            q = m.key_rotation[seg] * q
    return wp.transform(p, wp.normalize(q))


@wp.func
def motion_velocity(m: MotionParams, i: int, t: float, x: wp.vec3):
    """Rigid velocity (m/s) at world point ``x`` of object ``i`` at time ``t``: ``v + w x (x - c)``."""
    kind = m.kind[i]
    vel = wp.vec3(0.0)
    if kind == MOTION_ROTATE:
        vel = wp.cross(m.axis[i] * m.angular_velocity[i], x - m.pivot[i])
    elif kind == MOTION_TRANSLATE:
        vel = m.velocity[i]
    elif kind == MOTION_KEYFRAMES:
        seg, s = keyframe_segment(m, i, t)
        off = m.key_offset[i]
        n = m.key_count[i]
        if n > 1:
            t0 = m.key_time[seg]
            t1 = m.key_time[seg + 1]
            if t >= t0 and t < t1 and t >= m.key_time[off] and t < m.key_time[off + n - 1]:
                inv = 1.0 / (t1 - t0)
                p = wp.lerp(m.key_position[seg], m.key_position[seg + 1], s)
                q0 = m.key_rotation[seg]
                q1 = m.key_rotation[seg + 1]
                dq = q1 * wp.quat_inverse(q0)
                if dq[3] < 0.0:
                    dq = -dq
                axis, angle = wp.quat_to_axis_angle(dq)
                omega = wp.vec3(0.0)
                if angle > 1.0e-7:
                    omega = wp.normalize(axis) * (angle * inv)
                vel = (m.key_position[seg + 1] - m.key_position[seg]) * inv + wp.cross(omega, x - p)
    return vel


@wp.kernel
def pose_kernel(m: MotionParams, t: float, pose: wp.array[wp.transform]):
    i = wp.tid()
    pose[i] = motion_pose(m, i, t)


def evaluate_poses(m: MotionParams, t: float, pose):
    """Poses of all objects of ``m`` at host time ``t`` into ``pose`` (N,) ``wp.transform``."""
    if pose.shape[0] == 0:
        return
    wp.launch(pose_kernel, dim=pose.shape[0], inputs=[m, t], outputs=[pose], device=pose.device)
