"""Once-per-frame health of the particle state: largest speed and a non-finite flag.

``particle_health`` reduces the live particles ``[0, count[0])`` of one particle set into two
slots of ``health``: ``health[slot]`` the largest speed ``|v|`` (m/s) over the particles whose
position and velocity are finite, ``health[slot + 1]`` 1 if any position or velocity component
is NaN or infinite, else unchanged (0 after ``zero_()``). Both are maxima, so the result does
not depend on the order of the atomics. ``nonfinite_flag`` sets only a flag slot, for a further
per-particle vec3 quantity of the same set (the water's accelerations, which the cache stores).
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _finite3(a: wp.vec3) -> bool:
    return wp.isfinite(a[0]) and wp.isfinite(a[1]) and wp.isfinite(a[2])


@wp.kernel
def particle_health_kernel(
    x: wp.array[wp.vec3],
    v: wp.array[wp.vec3],
    count: wp.array[wp.int32],
    slot: int,
    health: wp.array[float],
):
    p = wp.tid()
    if p >= count[0]:
        return
    vp = v[p]
    if _finite3(x[p]) and _finite3(vp):
        wp.atomic_max(health, slot, wp.length(vp))
    else:
        wp.atomic_max(health, slot + 1, 1.0)


def particle_health(x, v, count, slot: int, health) -> None:
    """Folds the live particles of ``x``/``v`` (count: (1,) int32) into ``health[slot:slot + 2]``.

    On CUDA the launch covers the capacity (fixed size, capturable); on the CPU, where a launch is
    a serial loop and reading the count costs nothing, only the live particles."""
    n = x.shape[0] if x.device.is_cuda else min(int(count.numpy()[0]), x.shape[0])
    if n == 0:
        return
    wp.launch(particle_health_kernel, dim=n, inputs=[x, v, count, int(slot)], outputs=[health], device=x.device)


@wp.kernel
def nonfinite_flag_kernel(a: wp.array[wp.vec3], count: wp.array[wp.int32], slot: int, health: wp.array[float]):
    p = wp.tid()
    if p < count[0] and not _finite3(a[p]):
        wp.atomic_max(health, slot, 1.0)


def nonfinite_flag(a, count, slot: int, health) -> None:
    """``health[slot] = 1`` if any of the live ``a[0:count[0]]`` has a NaN or infinite component
    (launch sizes as :func:`particle_health`)."""
    n = a.shape[0] if a.device.is_cuda else min(int(count.numpy()[0]), a.shape[0])
    if n == 0:
        return
    wp.launch(nonfinite_flag_kernel, dim=n, inputs=[a, count, int(slot)], outputs=[health], device=a.device)
