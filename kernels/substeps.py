"""The CFL substep count of a step, decided on the device, and the step's device clocks.

``plan_substeps`` turns the max particle speed into ``n = ceil(dt * bound / (cfl dx))`` clamped
to [1, max_substeps] (``bound = max(max |v|, emitter speed) + |g| dt``, the speed reached during
the step), the substep length ``h = dt / n`` and the loop counter of the step's conditional
graph loop. Its arithmetic is float64 in the order of the host formula (the host passes
``|g| dt`` and ``cfl dx`` premultiplied, so no fused multiply-add can differ), so the count and
``h`` are bit-identical to ``math.ceil`` on the host. A non-finite speed gives ``max_substeps``
(the blow-up guard, once per frame, decides what to do with it).

``begin_step`` sets the float32 substep clock ``sim_time`` from the float64 step clock, advances
that clock by ``dt`` (as the host's ``time += dt``) and records ``n`` in the per-frame substep
record; ``finish_substep`` advances ``sim_time`` by ``h`` and counts the loop down.
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def plan_substeps_kernel(
    max_speed: wp.array[float],
    emitter_speed: wp.float64,
    growth: wp.float64,
    dt: wp.float64,
    cfl_dx: wp.float64,
    max_substeps: int,
    substep_n: wp.array[wp.int32],
    substeps_left: wp.array[wp.int32],
    substep_dt: wp.array[float],
):
    v = wp.float64(max_speed[0])
    speed = wp.max(v, emitter_speed) + growth
    x = dt * speed / cfl_dx
    n = max_substeps
    if wp.isfinite(v) and wp.isfinite(x):
        if x < wp.float64(max_substeps):
            n = wp.max(int(wp.ceil(x)), 1)
    substep_n[0] = n
    substeps_left[0] = n
    substep_dt[0] = wp.float32(dt / wp.float64(n))


@wp.kernel
def begin_step_kernel(
    dt: wp.float64,
    substep_n: wp.array[wp.int32],
    clock: wp.array[wp.float64],
    sim_time: wp.array[float],
    record_count: wp.array[wp.int32],
    record: wp.array[wp.int32],
):
    t = clock[0]
    sim_time[0] = wp.float32(t)
    clock[0] = t + dt
    k = record_count[0]
    if k < record.shape[0]:
        record[k] = substep_n[0]
    record_count[0] = k + 1


@wp.kernel
def finish_substep_kernel(substep_dt: wp.array[float], sim_time: wp.array[float], substeps_left: wp.array[wp.int32]):
    sim_time[0] = sim_time[0] + substep_dt[0]
    substeps_left[0] = substeps_left[0] - 1


def plan_substeps(max_speed, emitter_speed: float, growth: float, dt: float, cfl_dx: float, max_substeps: int,
                  substep_n, substeps_left, substep_dt) -> None:
    """``substep_n[0] = substeps_left[0] = n`` and ``substep_dt[0] = dt / n`` from ``max_speed[0]``."""
    wp.launch(
        plan_substeps_kernel, dim=1,
        inputs=[max_speed, wp.float64(emitter_speed), wp.float64(growth), wp.float64(dt), wp.float64(cfl_dx),
                int(max_substeps)],
        outputs=[substep_n, substeps_left, substep_dt], device=max_speed.device,
    )


def begin_step(dt: float, substep_n, clock, sim_time, record_count, record) -> None:
    """``sim_time[0] = float32(clock[0])``, ``clock[0] += dt``, ``n`` appended to the record."""
    wp.launch(begin_step_kernel, dim=1, inputs=[wp.float64(dt), substep_n],
              outputs=[clock, sim_time, record_count, record], device=clock.device)


def finish_substep(substep_dt, sim_time, substeps_left) -> None:
    """``sim_time[0] += substep_dt[0]`` and ``substeps_left[0] -= 1`` (the loop's condition)."""
    wp.launch(finish_substep_kernel, dim=1, inputs=[substep_dt], outputs=[sim_time, substeps_left],
              device=sim_time.device)
