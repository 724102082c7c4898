"""The water's acceleration as the foam stage reads it, and as the USD cache stores it.

The foam stage (foam_warp/foam/water.py) consumes only what the cache holds, so a foam re-run
from the cache (``--water-from``) equals the full run's foam. What the screen maps' D needs and
positions and velocities cannot give is the velocity change of each particle over its last step,
stored per particle as an acceleration (m/s^2, ``accelerations`` on the water PointInstancer):

    a_p = dv_p / dt_step                (dv_p: the step's velocity change summed over its substeps)
    d_p = |a_p| dt_step                 (the paper's d = |v(t + dt) - v(t)|, m/s, read by the splat)

Both runs compute d_p from the same float32 a_p, the one written to the cache.

``interval_clock`` sets the foam stage's float32 clock to the end of step ``end_step - back``,
``float32(float64(end_step - back) * dt_step)``, from a device step index, so the foam interval's
device work replays as one CUDA graph (foam_warp/simulation.py) although its clock changes.
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def accelerations_kernel(
    dv_sum: wp.array[wp.vec3], count: wp.array[wp.int32], inv_dt: float, accel: wp.array[wp.vec3]
):
    p = wp.tid()
    if p < count[0]:
        accel[p] = dv_sum[p] * inv_dt


@wp.kernel
def speed_change_kernel(
    accel: wp.array[wp.vec3], count: wp.array[wp.int32], dt: float, dv: wp.array[float]
):
    p = wp.tid()
    if p < count[0]:
        dv[p] = wp.length(accel[p]) * dt


@wp.kernel
def interval_clock_kernel(end_step: wp.array[wp.int32], back: int, step_dt: wp.float64, clock: wp.array[float]):
    clock[0] = wp.float32(wp.float64(end_step[0] - back) * step_dt)


def interval_clock(end_step, back: int, step_dt: float, clock) -> None:
    """``clock[0] = float32((end_step[0] - back) * step_dt)`` (s), on the device (capturable)."""
    wp.launch(interval_clock_kernel, dim=1, inputs=[end_step, int(back), wp.float64(step_dt)], outputs=[clock],
              device=clock.device)


def accelerations(dv_sum, count, dt: float, accel) -> None:
    """``accel = dv_sum / dt`` (m/s^2) for the live particles ``[0, count[0])``."""
    if accel.shape[0] == 0:
        return
    wp.launch(accelerations_kernel, dim=accel.shape[0], inputs=[dv_sum, count, 1.0 / float(dt)],
              outputs=[accel], device=accel.device)


def speed_change(accel, count, dt: float, dv) -> None:
    """``dv = |accel| dt`` (m/s) for the live particles ``[0, count[0])``."""
    if dv.shape[0] == 0:
        return
    wp.launch(speed_change_kernel, dim=dv.shape[0], inputs=[accel, count, float(dt)], outputs=[dv],
              device=dv.device)
