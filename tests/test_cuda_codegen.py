"""Every Warp module in kernels/ compiles to CUDA (sm_90 PTX through NVRTC) on any machine, so a
kernel that builds for the CPU but not for the GPU fails here, in CI without a GPU, rather than on
the GPU machine. Nothing is launched: the numbers on CUDA are the ``device`` tests' (on cuda:0
when present)."""
import importlib
import pkgutil

import pytest
import warp as wp

import foam_warp.kernels as kernels

ARCH = 90  # the H100 / H200 of the GPU machine


def nvrtc_archs() -> set:
    """The CUDA architectures this Warp build's NVRTC can target (empty without it)."""
    try:
        from warp._src.context import runtime
    except ImportError:
        return set()
    return set(getattr(runtime, "nvrtc_supported_archs", None) or ())


def kernel_modules() -> list[str]:
    names = []
    for info in pkgutil.iter_modules(kernels.__path__):
        module = importlib.import_module(f"{kernels.__name__}.{info.name}")
        if any(isinstance(v, wp.Kernel) for v in vars(module).values()):
            names.append(info.name)
    return names


@pytest.mark.skipif(ARCH not in nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")
@pytest.mark.parametrize("name", kernel_modules())
def test_module_compiles_for_cuda(name, tmp_path):
    module = importlib.import_module(f"{kernels.__name__}.{name}")
    (ptx,) = wp.compile_aot_module(module, arch=ARCH, module_dir=tmp_path, use_ptx=True)
    assert ptx.suffix == ".ptx" and ".entry" in ptx.read_text()
