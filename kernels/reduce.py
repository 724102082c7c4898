"""Launch shapes of the reducing kernels (the dot products of ``pcg.py`` and ``multigrid.smooth_dot``).

Each thread loops over a strided share of the items and each block sums its threads' values with
``wp.tile_sum`` into its own slot of a dot-product record, which the readers add up in a fixed
order: no float atomics, the same bits every run.
"""
import warp as wp

# Most blocks of a reducing kernel: each writes its partial sum into its own slot of the dot-product
# record (``pcg.py``), which the readers sum in a fixed order.
REDUCTION_BLOCKS = 1024


def reduction_slots(device) -> int:
    """Most blocks of a reducing kernel on ``device`` (the length of a dot product's record of
    partial sums): 8 per SM up to ``REDUCTION_BLOCKS`` on CUDA, 1 on the CPU."""
    device = wp.get_device(device)
    return min(8 * device.sm_count, REDUCTION_BLOCKS) if device.is_cuda else 1


def reduction_launch(n: int, device) -> tuple[int, int]:
    """(blocks, threads per block) of a reducing kernel over n items, each thread looping over
    every (blocks * threads)-th item: 256 threads on CUDA, one block of one thread on the CPU (a
    serial sum)."""
    device = wp.get_device(device)
    if not device.is_cuda:
        return 1, 1
    bd = 256
    return max(1, min((n + bd - 1) // bd, reduction_slots(device))), bd
