"""The CUDA inference rewrites of the denoiser (foam_warp/denoise/fused.py): same maps, fewer kernels."""
import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from foam_warp.denoise.fused import ConvReLU, MaxPool2x2, fuse_modules
from foam_warp.denoise.infer import denoise_arrays
from foam_warp.denoise.model import NetworkConfig, build_model, network_config, prepare_inference

torch.set_num_threads(1)
CUDA = torch.cuda.is_available()


def _perturbed(model, seed=1):
    """Random weights in the zero-initialised head, so the network changes its input."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        model.head.weight.copy_(torch.randn(model.head.weight.shape, generator=g) * 0.05)
    return model


def _maps(h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    M = (torch.rand(h, w, generator=g) < 0.7).float()
    D = torch.where(M > 0, torch.rand(h, w, generator=g) * 3.0, 0.0)
    Z = torch.where(M > 0, 2.0 + 0.5 * torch.rand(h, w, generator=g), math.inf)
    return D, Z, M


def _tiny(arch="unet", temporal=False):
    if arch == "dncnn":
        return build_model(network_config("dncnn", "small", temporal=temporal))
    return build_model(NetworkConfig(arch="unet", preset="small", kernel=5, channels=(8, 16, 16), convs=(2, 1, 2),
                                     decoder_channels=8, decoder_convs=(1, 2, 1), temporal=temporal))


@pytest.mark.parametrize("shape", [(2, 3, 8, 12), (1, 4, 7, 9)])
def test_strided_pool_is_max_pool(shape):
    x = torch.randn(shape).contiguous(memory_format=torch.channels_last)
    assert torch.equal(MaxPool2x2()(x), F.max_pool2d(x, 2))


def test_conv_relu_off_cuda_is_conv_then_relu():
    conv = nn.Conv2d(3, 5, 5, padding=2)
    x = torch.randn(1, 3, 9, 11)
    assert torch.equal(ConvReLU(conv)(x), F.relu(conv(x)))


@pytest.mark.parametrize("arch", ["unet", "dncnn"])
def test_fused_network_computes_the_same(arch):
    """Every conv + ReLU pair and pooling is rewritten, and the network's output is unchanged."""
    model = _perturbed(_tiny(arch, temporal=True))
    plain = prepare_inference(model, "cpu")
    fused = fuse_modules(prepare_inference(model, "cpu"))
    kinds = [type(m) for m in fused.modules()]
    assert ConvReLU in kinds and nn.ReLU not in kinds
    assert (MaxPool2x2 in kinds) == (arch == "unet") and nn.MaxPool2d not in kinds
    x = torch.randn(2, 6, 24, 40)
    with torch.no_grad():
        assert torch.equal(fused(x), plain(x))


def test_unfused_when_convs_off():
    fused = fuse_modules(prepare_inference(_tiny(), "cpu"), convs=False)
    kinds = [type(m) for m in fused.modules()]
    assert ConvReLU not in kinds and MaxPool2x2 in kinds


@pytest.mark.skipif(not CUDA, reason="needs CUDA")
@pytest.mark.parametrize("preset", ["compact", "fast"])
def test_cuda_inference_copy_is_fused_and_matches(preset):
    """On CUDA, prepare_inference fuses, and bf16 fused maps match the fp32 network's."""
    model = _perturbed(build_model(network_config("unet", preset, temporal=True)))
    dev = torch.device("cuda:0")
    net = prepare_inference(model, dev, torch.bfloat16, channels_last=True)
    kinds = [type(m) for m in net.modules()]
    assert ConvReLU in kinds and MaxPool2x2 in kinds
    ref = prepare_inference(model, "cpu")
    D, Z, M = _maps(150, 200)
    with torch.no_grad():
        Dr, Zr = denoise_arrays(ref, D, Z, M)
        Dg, Zg = denoise_arrays(net, D.to(dev), Z.to(dev), M.to(dev))
    c = M > 0
    torch.testing.assert_close(Dg.cpu()[c], Dr[c], rtol=3e-2, atol=3e-2)  # the bf16 tolerance of test_denoise
    torch.testing.assert_close(Zg.cpu()[c], Zr[c], rtol=3e-2, atol=3e-2)
    assert not torch.equal(Dr[c], D[c])  # the head's random weights change the maps


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_split_stem_keeps_the_fp32_inputs_precision(dtype):
    """A difference filter over a smooth depth ramp with 1e-3 noise: the split stem in 16 bits
    gives the fp32 stem's output to the output's rounding, where the plain 16-bit stem (input
    rounded to 16 bits) loses the noise."""
    from foam_warp.denoise.fused import SplitStemReLU

    g = torch.Generator().manual_seed(0)
    conv = nn.Conv2d(3, 8, 5, padding=2)
    with torch.no_grad():
        conv.weight.normal_(0, 0.2, generator=g)
        conv.weight -= conv.weight.mean(dim=(2, 3), keepdim=True)  # zero-sum kernels: differences
        conv.bias.uniform_(-1e-3, 1e-3, generator=g)
    y, x = torch.meshgrid(torch.linspace(0, 1, 24), torch.linspace(0, 1, 32), indexing="ij")
    z = 1.5 + 0.8 * x + 0.5 * y + 1e-3 * torch.randn(24, 32, generator=g)
    inp = torch.stack([z, 2.0 - z, torch.ones_like(z)])[None]
    with torch.no_grad():
        want = F.relu(conv(inp))
        got = SplitStemReLU(conv, dtype, fuse_relu=False)(inp).float()
        naive = F.relu(F.conv2d(inp.to(dtype), conv.weight.to(dtype), conv.bias.to(dtype), padding=2)).float()
    inner = (slice(None), slice(None), slice(2, -2), slice(2, -2))  # away from the zero padding's edge
    rounding = float((want.to(dtype).float() - want)[inner].abs().max())  # the output's own rounding
    err = float((got - want)[inner].abs().max())
    assert err <= 1.1 * rounding
    assert float((naive - want)[inner].abs().max()) > 20 * err


@pytest.mark.skipif(not CUDA, reason="needs CUDA")
def test_cuda_bf16_copy_runs_the_split_stem():
    from foam_warp.denoise.fused import SplitStemReLU

    model = _perturbed(build_model(network_config("unet", "fast", temporal=True)))
    net = prepare_inference(model, torch.device("cuda:0"), torch.bfloat16, channels_last=True)
    assert isinstance(net.fused_stem, SplitStemReLU)
    assert prepare_inference(model, torch.device("cuda:0"), torch.float32)._modules.get("fused_stem") is None
