"""External body forces on the MAC faces: gravity and vortex fields.

The vortex field (docs/scenes.md#forces, the paper's tornado) around an axis through ``center``
with unit direction ``a`` is ``F = s (a x r) / (|r|^2 + eps)^2``, ``r`` the part of
``x - center`` perpendicular to ``a``, ``s`` the strength (m^4/s^2) and ``eps`` the softening
(m^2). With ``a = z`` and ``s = 1`` it is the paper's ``(-y, x, 0) / (x^2 + y^2)^2``. Forces are
accelerations (m/s^2) and each face component gets ``dt * F`` at its own face position.
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def vortex_acceleration(x: wp.vec3, center: wp.vec3, axis: wp.vec3, strength: float, softening: float):
    """``s (a x r) / (|r|^2 + eps)^2`` with ``r`` the perpendicular offset of ``x`` from the axis."""
    d = x - center
    r = d - wp.dot(d, axis) * axis
    q = wp.dot(r, r) + softening
    return strength * wp.cross(axis, r) / (q * q)


@wp.func
def body_acceleration(
    x: wp.vec3,
    gravity: wp.vec3,
    vortex_center: wp.array[wp.vec3],
    vortex_axis: wp.array[wp.vec3],
    vortex_strength: wp.array[float],
    vortex_softening: wp.array[float],
):
    """Gravity plus every vortex field at ``x`` (m/s^2): the acceleration of water in free flight."""
    a = gravity
    for n in range(vortex_center.shape[0]):
        a += vortex_acceleration(x, vortex_center[n], vortex_axis[n], vortex_strength[n], vortex_softening[n])
    return a


@wp.kernel
def add_body_forces_kernel(
    lower: wp.vec3,
    dx: float,
    offset: wp.vec3,
    component: int,
    gravity: wp.vec3,
    vortex_center: wp.array[wp.vec3],
    vortex_axis: wp.array[wp.vec3],
    vortex_strength: wp.array[float],
    vortex_softening: wp.array[float],
    dt: wp.array[float],
    face: wp.array3d[float],
):
    i, j, k = wp.tid()
    x = lower + dx * (wp.vec3(float(i), float(j), float(k)) + offset)
    a = body_acceleration(x, gravity, vortex_center, vortex_axis, vortex_strength, vortex_softening)
    face[i, j, k] = face[i, j, k] + dt[0] * a[component]


FACE_OFFSETS = ((0.0, 0.5, 0.5), (0.5, 0.0, 0.5), (0.5, 0.5, 0.0))


def add_body_forces(
    lower,
    dx: float,
    gravity,
    vortex_center,
    vortex_axis,
    vortex_strength,
    vortex_softening,
    dt,
    face_u,
    face_v,
    face_w,
) -> None:
    """``face += dt[0] * (gravity + sum of vortex fields)`` on every face of the three components.

    ``dt`` is a (1,) device array so the launch stays valid inside a captured graph."""
    for component, face in enumerate((face_u, face_v, face_w)):
        wp.launch(
            add_body_forces_kernel,
            dim=face.shape,
            inputs=[
                wp.vec3(*lower),
                float(dx),
                wp.vec3(*FACE_OFFSETS[component]),
                component,
                wp.vec3(*gravity),
                vortex_center,
                vortex_axis,
                vortex_strength,
                vortex_softening,
                dt,
            ],
            outputs=[face],
            device=face.device,
        )
