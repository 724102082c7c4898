"""The water's per-frame counters gathered into one device array, so a frame reads them in one copy.

``count_covered`` adds the map nodes some water covers into a counter of the same readback (the
first frame's check that the camera sees water).

Layout of ``out`` (float64; every counter is an integer below 2^53 or a float32, so exact): the
``HEADER_KEYS`` counters, then the ``R`` substep counts of the step record, then the pressure
record's ``P`` iterations, ``P`` relative residuals and ``P`` convergence flags; :func:`unpack`
reads them back by name.
"""
import warp as wp

wp.set_module_options({"enable_backward": False})

HEADER_KEYS = ("particle_count", "emitted", "dropped", "steps", "solves", "missed")
"""The counters at the head of ``out``, in the order ``gather_kernel`` writes them."""
HEADER = len(HEADER_KEYS)


@wp.kernel
def gather_kernel(
    particle_count: wp.array[wp.int32],
    emit_total: wp.array[wp.int64],
    emit_dropped: wp.array[wp.int64],
    step_count: wp.array[wp.int32],
    step_substeps: wp.array[wp.int32],
    solve_count: wp.array[int],
    solve_missed: wp.array[int],
    solve_iterations: wp.array[int],
    solve_residual: wp.array[float],
    solve_converged: wp.array[int],
    out: wp.array[wp.float64],
):
    i = wp.tid()
    if i == 0:
        out[0] = wp.float64(particle_count[0])
        out[1] = wp.float64(emit_total[0])
        out[2] = wp.float64(emit_dropped[0])
        out[3] = wp.float64(step_count[0])
        out[4] = wp.float64(solve_count[0])
        out[5] = wp.float64(solve_missed[0])
    r = step_substeps.shape[0]
    p = solve_iterations.shape[0]
    if i < r:
        out[HEADER + i] = wp.float64(step_substeps[i])
    if i < p:
        out[HEADER + r + i] = wp.float64(solve_iterations[i])
        out[HEADER + r + p + i] = wp.float64(solve_residual[i])
        out[HEADER + r + 2 * p + i] = wp.float64(solve_converged[i])


def size(steps: int, solves: int) -> int:
    """Length of ``out`` for a step record of ``steps`` and a pressure record of ``solves`` entries."""
    return HEADER + steps + 3 * solves


def unpack(host, steps: int, solves: int) -> dict:
    """The parts of a host copy of ``out`` (of a step record of ``steps`` and a pressure record of
    ``solves`` entries) by name: the ``HEADER_KEYS`` counters as ints, and the record arrays
    ``substeps``, ``iterations``, ``residuals`` and ``converged``."""
    body = host[HEADER:]
    r, p = steps, solves
    return {**{k: int(v) for k, v in zip(HEADER_KEYS, host[:HEADER])}, "substeps": body[:r],
            "iterations": body[r:r + p], "residuals": body[r + p:r + 2 * p], "converged": body[r + 2 * p:]}


def gather(particle_count, emit_total, emit_dropped, step_count, step_substeps, solve_count, solve_missed,
           solve_iterations, solve_residual, solve_converged, out) -> None:
    """Fills ``out`` (see the module docstring) from the device counters and records."""
    wp.launch(
        gather_kernel, dim=max(step_substeps.shape[0], solve_iterations.shape[0]),
        inputs=[particle_count, emit_total, emit_dropped, step_count, step_substeps, solve_count, solve_missed,
                solve_iterations, solve_residual, solve_converged],
        outputs=[out], device=out.device,
    )


@wp.kernel
def count_covered_kernel(mask: wp.array2d[float], count: wp.array[wp.int32]):
    j, i = wp.tid()
    if mask[j, i] > 0.0:
        wp.atomic_add(count, 0, 1)


def count_covered(mask, count) -> None:
    """Adds the nodes of ``mask`` (the maps' M) that water covers to ``count[0]`` (int32)."""
    wp.launch(count_covered_kernel, dim=mask.shape, inputs=[mask], outputs=[count], device=mask.device)
