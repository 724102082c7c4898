"""Velocity extrapolation from the liquid into the air, a few face layers deep.

A face is valid when it touches a FLUID cell. Each layer is a breadth-first sweep: every invalid
face with at least one valid neighbour (the 6 face-neighbours of the same component) takes the
average of its valid neighbours and becomes valid; faces no layer reaches are set to 0. Layers
ping-pong between two buffers so no thread reads what another writes in the same launch: the
result is deterministic on every device.
"""
import warp as wp

from .common import FLUID

wp.set_module_options({"enable_backward": False})


@wp.func
def _is_fluid(cell_type: wp.array3d[wp.int32], c: wp.vec3i):
    if c[0] < 0 or c[1] < 0 or c[2] < 0:
        return False
    if c[0] >= cell_type.shape[0] or c[1] >= cell_type.shape[1] or c[2] >= cell_type.shape[2]:
        return False
    return cell_type[c[0], c[1], c[2]] == FLUID


@wp.kernel
def mark_valid_faces_kernel(cell_type: wp.array3d[wp.int32], normal: wp.vec3i, valid: wp.array3d[wp.int32]):
    i, j, k = wp.tid()
    # The face (i, j, k) of the component along ``normal`` separates cells (i, j, k) - normal and (i, j, k).
    c = wp.vec3i(i, j, k)
    valid[i, j, k] = wp.where(_is_fluid(cell_type, c) or _is_fluid(cell_type, c - normal), 1, 0)


@wp.func
def _add_if_valid(face: wp.array3d[float], valid: wp.array3d[wp.int32], i: int, j: int, k: int, acc: wp.vec2):
    if i < 0 or j < 0 or k < 0 or i >= face.shape[0] or j >= face.shape[1] or k >= face.shape[2]:
        return acc
    if valid[i, j, k] == 0:
        return acc
    return acc + wp.vec2(face[i, j, k], 1.0)


@wp.kernel
def extrapolate_layer_kernel(
    face_in: wp.array3d[float],
    valid_in: wp.array3d[wp.int32],
    face_out: wp.array3d[float],
    valid_out: wp.array3d[wp.int32],
):
    i, j, k = wp.tid()
    if valid_in[i, j, k] != 0:
        face_out[i, j, k] = face_in[i, j, k]
        valid_out[i, j, k] = 1
        return
    acc = wp.vec2(0.0, 0.0)
    acc = _add_if_valid(face_in, valid_in, i - 1, j, k, acc)
    acc = _add_if_valid(face_in, valid_in, i + 1, j, k, acc)
    acc = _add_if_valid(face_in, valid_in, i, j - 1, k, acc)
    acc = _add_if_valid(face_in, valid_in, i, j + 1, k, acc)
    acc = _add_if_valid(face_in, valid_in, i, j, k - 1, acc)
    acc = _add_if_valid(face_in, valid_in, i, j, k + 1, acc)
    if acc[1] > 0.0:
        face_out[i, j, k] = acc[0] / acc[1]
        valid_out[i, j, k] = 1
    else:
        face_out[i, j, k] = 0.0
        valid_out[i, j, k] = 0


def extrapolate_velocity(cell_type, axis: int, layers: int, face, face_tmp, valid_a, valid_b) -> None:
    """Extrapolates the ``axis`` component ``face`` (in place) ``layers`` face layers into the air.

    ``face_tmp``, ``valid_a`` and ``valid_b`` are scratch arrays of ``face``'s shape; on return
    ``valid_a`` or ``valid_b`` (the last written) marks the faces that hold a velocity."""
    device = face.device
    wp.launch(mark_valid_faces_kernel, dim=face.shape, inputs=[cell_type, wp.vec3i(*[int(a == axis) for a in range(3)])], outputs=[valid_a], device=device)
    src, dst = (face, valid_a), (face_tmp, valid_b)
    for _ in range(layers):
        wp.launch(extrapolate_layer_kernel, dim=face.shape, inputs=[src[0], src[1]], outputs=[dst[0], dst[1]], device=device)
        src, dst = dst, src
    if src[0] is not face:
        wp.copy(face, src[0])
