"""kernels/common.py's hash_u32 against a NumPy PCG reference (values unchanged by the
unsigned-constant fix that silenced the C++ conversion warning)."""
import numpy as np
import warp as wp

from foam_warp.kernels import common


@wp.kernel
def _hash_kernel(x: wp.array[wp.uint32], out: wp.array[wp.uint32]):
    i = wp.tid()
    out[i] = common.hash_u32(x[i])


def _pcg_reference(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.uint64)
    mask = np.uint64(0xFFFFFFFF)
    x = (x * np.uint64(747796405) + np.uint64(2891336453)) & mask
    w = (((x >> ((x >> np.uint64(28)) + np.uint64(4))) ^ x) * np.uint64(277803737)) & mask
    return ((w >> np.uint64(22)) ^ w).astype(np.uint32)


def test_hash_matches_reference(device):
    rng = np.random.default_rng(0)
    x = np.concatenate([np.arange(4096, dtype=np.uint32), rng.integers(0, 2**32, 4096, dtype=np.uint32),
                        np.array([2**31 - 1, 2**31, 2**32 - 1], dtype=np.uint32)])
    xs = wp.array(x, dtype=wp.uint32, device=device)
    out = wp.zeros_like(xs)
    wp.launch(_hash_kernel, dim=len(x), inputs=[xs, out], device=device)
    np.testing.assert_array_equal(out.numpy(), _pcg_reference(x))
