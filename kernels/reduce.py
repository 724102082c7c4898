"""Launch shapes of the reducing kernels (the dot products of ``pcg.py`` and ``multigrid.smooth_dot``).

Each thread loops over a strided share of the items and each block sums its threads' values with
``wp.tile_sum`` into its own slot of a dot-product record, which the readers add up in a fixed
order: no float atomics, the same bits every run.
"""
import warp as wp

# Most blocks of a reducing kernel: each writes its partial sum into its own slot of the dot-product
# record (``pcg.py``), which the readers sum in a fixed order.
REDUCTION_BLOCKS = 1024
# Blocks of a CPU launch with ``wp.config.enable_cpu_blocks`` (cooperative lanes, as on CUDA).
CPU_BLOCKS = 16


def cooperative(device) -> bool:
    """Whether ``device`` runs blocks of many threads: CUDA, or the CPU with ``enable_cpu_blocks``
    (Warp's experimental fibers, which lets the CPU tests run the CUDA launch shapes)."""
    device = wp.get_device(device)
    return device.is_cuda or bool(wp.config.enable_cpu_blocks)


def reduction_slots(device) -> int:
    """Most blocks of a reducing kernel on ``device`` (the length of a dot product's record of
    partial sums): 8 per SM up to ``REDUCTION_BLOCKS`` on CUDA, 1 on the CPU."""
    device = wp.get_device(device)
    if device.is_cuda:
        return min(8 * device.sm_count, REDUCTION_BLOCKS)
    return CPU_BLOCKS if cooperative(device) else 1


def reduction_launch(n: int, device) -> tuple[int, int]:
    """(blocks, threads per block) of a reducing kernel over n items, each thread looping over
    every (blocks * threads)-th item: 256 threads on CUDA, one block of one thread on the CPU (a
    serial sum)."""
    device = wp.get_device(device)
    if not cooperative(device):
        return 1, 1
    bd = 256 if device.is_cuda else 64
    return max(1, min((n + bd - 1) // bd, reduction_slots(device))), bd
