"""The water's acceleration as the foam stage reads it, and as the USD cache stores it.

The foam stage (foam_warp/foam/water.py) consumes only what the cache holds, so a foam re-run
from the cache (``--water-from``) equals the full run's foam. What the screen maps' D needs and
positions and velocities cannot give is the velocity change of each particle over its last step,
stored per particle as an acceleration (m/s^2, ``accelerations`` on the water PointInstancer):

    a_p = dv_p / dt_step                (dv_p: the step's velocity change summed over its substeps)
    b_p = g + sum of vortex fields at x_p   (the body forces: what water in free flight feels)
    d_p = min(|a_p|, |a_p - b_p|) dt_step   (m/s, read by the splat as D)

The paper's d is |v(t + dt) - v(t)|, i.e. |a_p| dt, which a free-falling sheet drives to g: at
the default ramp it foams in mid-air, before it lands. d_p is ours (docs/foam.md): the
acceleration by which a parcel departs from both states in which water does not break, resting
on its support (a = 0: water at rest, or in steady straight flow) and flying free (a = b: free
fall, a ballistic jet, water swirling in a vortex field without touching anything). Both hold
only away from impacts, so d_p is zero in free fall and at rest and large where falling water is
stopped, where a solid strikes it, and where a crest plunges into the water below. In supported
water it is |a_p| (|a_p - b_p| is about g there), the paper's quantity.

Both runs compute d_p from the same float32 a_p, the one written to the cache, and the scene's
body forces.

``interval_clock`` sets the foam stage's float32 clock to the end of step ``end_step - back``,
``float32(float64(end_step - back) * dt_step)``, from a device step index, so the foam interval's
device work replays as one CUDA graph (foam_warp/simulation.py) although its clock changes.
"""
import warp as wp

from .forces import body_acceleration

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
    accel: wp.array[wp.vec3],
    x: wp.array[wp.vec3],
    count: wp.array[wp.int32],
    dt: float,
    gravity: wp.vec3,
    vortex_center: wp.array[wp.vec3],
    vortex_axis: wp.array[wp.vec3],
    vortex_strength: wp.array[float],
    vortex_softening: wp.array[float],
    dv: wp.array[float],
):
    p = wp.tid()
    if p < count[0]:
        a = accel[p]
        b = body_acceleration(x[p], gravity, vortex_center, vortex_axis, vortex_strength, vortex_softening)
        dv[p] = wp.min(wp.length(a), wp.length(a - b)) * dt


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


def speed_change(accel, x, count, dt: float, forces, dv) -> None:
    """``dv = min(|a|, |a - b(x)|) dt`` (m/s) for the live particles ``[0, count[0])``; ``forces``
    (foam_warp/sim/forces.py BodyForces) gives the body acceleration b."""
    if dv.shape[0] == 0:
        return
    wp.launch(speed_change_kernel, dim=dv.shape[0],
              inputs=[accel, x, count, float(dt), wp.vec3(*forces.gravity), forces.vortex_center,
                      forces.vortex_axis, forces.vortex_strength, forces.vortex_softening],
              outputs=[dv], device=dv.device)
