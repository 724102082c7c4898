"""The network denoiser's input and output in the simulation loop: normalisation and residual.

These kernels are the in-loop copy of ``foam_warp.denoise.model``'s ``z_statistics``,
``normalize_maps`` and ``apply_residual`` for one map of shape (H, W): a handful of launches on
preallocated arrays, no host synchronisation, so a CUDA graph can capture them with the network.
The torch functions remain the reference (training runs them on batches); the tests compare both.

Per map, with covered = M > 0.5 (the constants are the network config's):

- depth statistics over the covered nodes (``z_statistics``), in two passes: n = max(count, 1),
  mean = sum(Z) / n, var = sum((Z - mean)^2) / n, std = max(sqrt(var), z_eps), stored on the
  device as ``stats = [mean, std]``. Each pass sums per block (``reduce.py``'s launch shapes:
  each thread loops over a strided share of the nodes, ``wp.tile_sum`` adds a block's values into
  its own slot of ``partials``) and a one-block kernel adds the slots in a fixed order: no float
  atomics, the same bits every run. The sums are kept in float64 (torch sums float32 with
  pairwise accumulation, a serial float32 sum over a whole map on the CPU would not be as close);
  mean and std are float32 like torch's.
- the network input x (``normalize_maps``), an (Hp, Wp, C) array (the memory of a channels-last
  (1, C, Hp, Wp) tensor) zero-padded on the right and bottom up to (Hp, Wp): c0 = D / d_scale,
  c1 = (Z - mean) / std, c2 = 1 on covered nodes, 0 elsewhere; when C = 6 (a temporal network)
  the previous frame's refined maps, normalised with this frame's statistics, where
  had = isfinite(prev_Z) and valid[0] > 0.5: c3 = prev_D / d_scale, c4 = (prev_Z - mean) / std,
  c5 = 1 where had, 0 elsewhere (all 0 without a previous frame).
- the denoised maps from the network's residual r (``apply_residual``): on covered nodes
  D* = max(D + d_scale res_scale_d r0, 0) and Z* = Z + std res_scale_z r1, elsewhere D* = 0 and
  Z* = +inf; a temporal network's state takes D*, Z* and valid = 1 in the same launch.
"""
import warp as wp

from .reduce import REDUCTION_BLOCKS, reduction_launch

wp.set_module_options({"enable_backward": False})

# rows of ``partials``
COUNT = 0
SUM = 1
SQUARES = 2
# entries of ``stats``
MEAN = 0
STD = 1

_BLOCKS = wp.constant(REDUCTION_BLOCKS)
_COUNT = wp.constant(COUNT)
_SUM = wp.constant(SUM)
_SQUARES = wp.constant(SQUARES)
_MEAN = wp.constant(MEAN)
_STD = wp.constant(STD)


@wp.func
def _total(partials: wp.array2d[wp.float64], row: int):
    """Sum of a row of block partial sums, in a fixed order (cooperative: every thread of the
    block calls it); slots past the row's length read as 0."""
    return wp.tile_sum(wp.tile_load(partials, shape=(1, _BLOCKS), offset=(row, 0)))[0]


@wp.kernel
def depth_sum_kernel(depth: wp.array2d[float], mask: wp.array2d[float], blocks: int,
                     partials: wp.array2d[wp.float64]):
    block, lane = wp.tid()
    w = depth.shape[1]
    count = wp.float64(0.0)
    total = wp.float64(0.0)
    for c in range(block * wp.block_dim() + lane, depth.shape[0] * w, blocks * wp.block_dim()):
        j = c / w
        i = c % w
        if mask[j, i] > 0.5:
            count += wp.float64(1.0)
            total += wp.float64(depth[j, i])
    sc = wp.tile_sum(wp.tile(count))
    st = wp.tile_sum(wp.tile(total))
    if lane == 0:
        partials[_COUNT, block] = sc[0]
        partials[_SUM, block] = st[0]


@wp.kernel
def depth_mean_kernel(partials: wp.array2d[wp.float64], stats: wp.array[float]):
    _block, lane = wp.tid()
    n = wp.max(_total(partials, _COUNT), wp.float64(1.0))
    total = _total(partials, _SUM)
    if lane == 0:
        stats[_MEAN] = float(total / n)


@wp.kernel
def depth_squares_kernel(depth: wp.array2d[float], mask: wp.array2d[float], stats: wp.array[float], blocks: int,
                         partials: wp.array2d[wp.float64]):
    block, lane = wp.tid()
    w = depth.shape[1]
    mean = stats[_MEAN]
    total = wp.float64(0.0)
    for c in range(block * wp.block_dim() + lane, depth.shape[0] * w, blocks * wp.block_dim()):
        j = c / w
        i = c % w
        if mask[j, i] > 0.5:
            d = depth[j, i] - mean
            total += wp.float64(d * d)
    s = wp.tile_sum(wp.tile(total))
    if lane == 0:
        partials[_SQUARES, block] = s[0]


@wp.kernel
def depth_std_kernel(partials: wp.array2d[wp.float64], z_eps: float, stats: wp.array[float]):
    _block, lane = wp.tid()
    n = wp.max(_total(partials, _COUNT), wp.float64(1.0))
    total = _total(partials, _SQUARES)
    if lane == 0:
        stats[_STD] = wp.max(float(wp.sqrt(total / n)), z_eps)


@wp.kernel
def network_input_kernel(
    accel: wp.array2d[float],
    depth: wp.array2d[float],
    mask: wp.array2d[float],
    prev_accel: wp.array2d[float],
    prev_depth: wp.array2d[float],
    prev_valid: wp.array[float],
    stats: wp.array[float],
    d_scale: float,
    has_prev: int,
    x: wp.array3d[float],
):
    j, i = wp.tid()
    inside = j < mask.shape[0] and i < mask.shape[1]
    mean = stats[_MEAN]
    std = stats[_STD]
    xd = float(0.0)
    xz = float(0.0)
    xm = float(0.0)
    if inside:
        if mask[j, i] > 0.5:
            xd = accel[j, i] / d_scale
            xz = (depth[j, i] - mean) / std
            xm = 1.0
    x[j, i, 0] = xd
    x[j, i, 1] = xz
    x[j, i, 2] = xm
    if x.shape[2] > 3:
        pd = float(0.0)
        pz = float(0.0)
        pm = float(0.0)
        if inside and has_prev != 0:
            z = prev_depth[j, i]
            if wp.isfinite(z) and prev_valid[0] > 0.5:
                pd = prev_accel[j, i] / d_scale
                pz = (z - mean) / std
                pm = 1.0
        x[j, i, 3] = pd
        x[j, i, 4] = pz
        x[j, i, 5] = pm


@wp.kernel
def apply_residual_kernel(
    accel: wp.array2d[float],
    depth: wp.array2d[float],
    mask: wp.array2d[float],
    r: wp.array3d[float],
    stats: wp.array[float],
    d_gain: float,
    res_scale_z: float,
    has_prev: int,
    out_accel: wp.array2d[float],
    out_depth: wp.array2d[float],
    prev_accel: wp.array2d[float],
    prev_depth: wp.array2d[float],
    prev_valid: wp.array[float],
):
    j, i = wp.tid()
    d = float(0.0)
    z = float(wp.inf)
    if mask[j, i] > 0.5:
        d = wp.max(accel[j, i] + d_gain * r[0, j, i], 0.0)
        z = depth[j, i] + (stats[_STD] * res_scale_z) * r[1, j, i]
    out_accel[j, i] = d
    out_depth[j, i] = z
    if has_prev != 0:
        prev_accel[j, i] = d
        prev_depth[j, i] = z
        if j == 0 and i == 0:
            prev_valid[0] = 1.0


def partials_shape(shape, device) -> tuple[int, int]:
    """Shape of the ``partials`` record of :func:`depth_statistics` for maps of ``shape`` on
    ``device``: (3, blocks of the reducing launch). Its length fixes the launch, so allocate it for
    the device as configured when the statistics run (``reduce.cooperative``)."""
    return 3, reduction_launch(int(shape[0]) * int(shape[1]), device)[0]


def _launch_reduce(kernel, inputs, partials):
    blocks = int(partials.shape[1])
    n = int(inputs[0].shape[0]) * int(inputs[0].shape[1])
    wp.launch_tiled(kernel, dim=[blocks], inputs=[*inputs, blocks], outputs=[partials],
                    block_dim=reduction_launch(n, partials.device)[1], device=partials.device)


def _launch_one_block(kernel, inputs, stats):
    wp.launch_tiled(kernel, dim=[1], inputs=inputs, outputs=[stats],
                    block_dim=reduction_launch(1, stats.device)[1], device=stats.device)


def depth_statistics(depth, mask, z_eps: float, partials, stats) -> None:
    """stats = [mean, std] of ``depth`` over the nodes where ``mask`` > 0.5 (four launches).

    ``partials``: float64 of :func:`partials_shape`, scratch (needs no zeroing)."""
    _launch_reduce(depth_sum_kernel, [depth, mask], partials)
    _launch_one_block(depth_mean_kernel, [partials], stats)
    _launch_reduce(depth_squares_kernel, [depth, mask, stats], partials)
    _launch_one_block(depth_std_kernel, [partials, float(z_eps)], stats)


def network_input(accel, depth, mask, prev, stats, d_scale: float, x) -> None:
    """Writes the normalised network input into ``x`` (Hp, Wp, C), Hp >= H, Wp >= W, C 3 or 6.

    prev: the previous frame's (D*, Z*, valid) (maps like ``accel``, valid (1,)) read by a
    temporal network's channels; None: no previous frame (those channels 0)."""
    pd, pz, valid = prev if prev is not None else (None, None, None)
    wp.launch(network_input_kernel, dim=(x.shape[0], x.shape[1]),
              inputs=[accel, depth, mask, pd, pz, valid, stats, float(d_scale), int(prev is not None)],
              outputs=[x], device=x.device)


def apply_residual(accel, depth, mask, r, stats, d_gain: float, res_scale_z: float, out_accel, out_depth,
                   prev=None) -> None:
    """Writes the denoised maps into ``out_accel``, ``out_depth`` from the residual r (2, H', W'),
    H' >= H, W' >= W (any strides), d_gain = d_scale * res_scale_d. prev: a temporal network's
    state (D*, Z*, valid), which takes D*, Z* and valid = 1; None: no state."""
    pd, pz, valid = prev if prev is not None else (None, None, None)
    wp.launch(apply_residual_kernel, dim=mask.shape,
              inputs=[accel, depth, mask, r, stats, float(d_gain), float(res_scale_z), int(prev is not None)],
              outputs=[out_accel, out_depth, pd, pz, valid], device=mask.device)
