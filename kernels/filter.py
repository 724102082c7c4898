"""Separable binomial filters of the projection maps over covered nodes (Kim & Kim 2022, Eq 6, Fig 5).

A binomial filter of odd size n weighs the node at offset k in [-(n-1)/2, (n-1)/2] by
``C(n-1, k + (n-1)/2)``. It runs separably, a horizontal pass then a vertical pass; each
pass sums only covered nodes inside the map (M = 1) and divides by the sum of the
weights it actually used, so a constant map stays constant and values never leak into
or out of uncovered nodes: uncovered nodes stay uncovered (depth +inf, acceleration 0).
The depth map Z and the acceleration map D are filtered together with the same sizes.

Sizes (per output node, in both passes):

- fixed: n = ``fixed_size`` (3 for the paper's classic filter);
- adaptive (Eq 6): ``n* = |d| alpha`` if ``|d| > eta`` else 3, with d the raw
  acceleration D at the output node; ``n* = 2 floor(|d| alpha / 2) + 1`` makes it odd
  (at least 1, which leaves the node as it is) and it is clamped to ``max_size``
  (the launcher passes the largest odd size not above the scene's ``max_size``).
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def adaptive_size(d: float, alpha: float, eta: float, max_size: int):
    """Filter size n* of Eq 6 for acceleration d: odd, at most ``max_size`` (odd)."""
    a = wp.abs(d)
    n = 3
    if a > eta:
        s = wp.min(a * alpha, float(max_size))
        n = 2 * int(0.5 * s) + 1
    return wp.min(n, max_size)


@wp.kernel
def binomial_pass_kernel(
    src_accel: wp.array2d[float],
    src_depth: wp.array2d[float],
    size_accel: wp.array2d[float],
    mask: wp.array2d[float],
    axis: int,
    adaptive: int,
    fixed_size: int,
    alpha: float,
    eta: float,
    max_size: int,
    dst_accel: wp.array2d[float],
    dst_depth: wp.array2d[float],
):
    j, i = wp.tid()
    if mask[j, i] == 0.0:
        dst_accel[j, i] = 0.0
        dst_depth[j, i] = wp.inf
        return
    n = fixed_size
    if adaptive != 0:
        n = adaptive_size(size_accel[j, i], alpha, eta, max_size)
    half = n / 2
    di = 1
    dj = 0
    if axis == 1:
        di = 0
        dj = 1
    ny = mask.shape[0]
    nx = mask.shape[1]
    weight = float(1.0)
    sum_w = float(0.0)
    sum_a = float(0.0)
    sum_z = float(0.0)
    for m in range(n):
        ii = i + (m - half) * di
        jj = j + (m - half) * dj
        if ii >= 0 and ii < nx and jj >= 0 and jj < ny:
            if mask[jj, ii] != 0.0:
                sum_w += weight
                sum_a += weight * src_accel[jj, ii]
                sum_z += weight * src_depth[jj, ii]
        # C(n-1, m+1) = C(n-1, m) (n-1-m) / (m+1)
        weight = weight * float(n - 1 - m) / float(m + 1)
    dst_accel[j, i] = sum_a / sum_w
    dst_depth[j, i] = sum_z / sum_w


def binomial_pass(src_accel, src_depth, size_accel, mask, axis: int, adaptive: bool, fixed_size: int,
                  alpha: float, eta: float, max_size: int, dst_accel, dst_depth) -> None:
    """One 1D pass along ``axis`` (0: along a row, i; 1: along a column, j) of D and Z together.

    ``size_accel`` is the raw acceleration map that picks the adaptive size of each node;
    ``max_size`` must be odd. The destination maps must not alias the sources.
    """
    wp.launch(binomial_pass_kernel, dim=mask.shape,
              inputs=[src_accel, src_depth, size_accel, mask, int(axis), int(bool(adaptive)), int(fixed_size),
                      float(alpha), float(eta), int(max_size)],
              outputs=[dst_accel, dst_depth], device=mask.device)


def largest_odd_size(max_size: int) -> int:
    """The largest odd filter size not above ``max_size`` (at least 1)."""
    n = int(max_size)
    if n % 2 == 0:
        n -= 1
    return max(n, 1)
