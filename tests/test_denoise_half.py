"""The half-resolution U-Net (``unshuffle=2``, preset ``compact_half``): pixel-unshuffled input,
pixel-shuffled residual, nothing at full resolution."""
import torch

from foam_warp.denoise.infer import denoise_arrays
from foam_warp.denoise.model import (NetworkConfig, build_model, count_parameters, network_config, normalize_maps,
                                     temporal_state)
from test_denoise import _maps, _perturbed

torch.set_num_threads(1)


def _tiny_half(**kw):
    """A 2-level half-resolution network (fast on one CPU thread): padding period 2 x 2^2 = 8."""
    return build_model(NetworkConfig(arch="unet", preset="compact_half", kernel=3, channels=(8, 16), convs=(2, 1),
                                     decoder_channels=8, decoder_convs=(1, 1), unshuffle=2, **kw))


def test_compact_half_is_compact_at_half_resolution_and_untrained_is_identity():
    cfg = network_config("unet", "compact_half")
    model = build_model(cfg).eval()
    compact = build_model(network_config("unet", "compact"))
    assert cfg.unshuffle == 2 and model.stem.in_channels == 12 and model.head.out_channels == 8
    assert abs(count_parameters(model) / count_parameters(compact) - 1) < 0.01  # the same network, but stem and head
    sizes = []
    hooks = [m.register_forward_hook(lambda m, i, o: sizes.append(tuple(o.shape[-2:])))
             for m in model.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d))]
    D, Z, M = _maps(37, 53)  # padded to 64 x 64, unshuffled to 32 x 32, cropped back
    with torch.no_grad():
        Ds, Zs = denoise_arrays(model, D, Z, M)
    for h in hooks:
        h.remove()
    assert max(sizes) == (32, 32)  # no convolution at the map's resolution
    c = M > 0
    assert Ds.shape == (37, 53) and torch.equal(Ds[c], D[c]) and torch.equal(Zs[c], Z[c])


def test_head_channels_land_on_their_node_of_each_block():
    """Head channel 4c + 2a + b is the residual of map channel c at node (2i + a, 2j + b)."""
    model = _tiny_half().eval()
    torch.nn.init.zeros_(model.head.weight)
    with torch.no_grad():
        model.head.bias.copy_(torch.arange(8, dtype=torch.float32))
        r = model(torch.zeros(1, 3, 13, 10))
    assert r.shape == (1, 2, 13, 10)
    for c in range(2):
        for a in range(2):
            for b in range(2):
                assert torch.all(r[0, c, a::2, b::2] == 4 * c + 2 * a + b)


def test_odd_sizes_and_translation_by_the_padding_period():
    model = _perturbed(_tiny_half()).eval()
    for shape in [(5, 3), (37, 53)]:
        D, Z, M = _maps(*shape)
        with torch.no_grad():
            Ds, Zs = denoise_arrays(model, D, Z, M)
        c = M > 0
        assert Ds.shape == shape and torch.all(torch.isfinite(Zs[c])) and torch.all(torch.isinf(Zs[~c]))
        assert not torch.equal(Ds[c], D[c])
    D, Z, M = _maps(96, 96, coverage=1.0)
    x = normalize_maps(model.config, D[None], Z[None], M[None]).x
    with torch.no_grad():
        a, b = model(x), model(x[..., 8:])
    m = 24  # beyond the receptive field's reach of the zero padding
    torch.testing.assert_close(a[..., m:-m, m + 8:-m], b[..., m:-m, m:-m], atol=1e-5, rtol=0)


def test_temporal_init_of_a_half_resolution_network_computes_the_same():
    plain = _perturbed(_tiny_half()).eval()
    cfg, state = temporal_state(plain.config, plain.state_dict())
    temporal = build_model(cfg).eval()
    temporal.load_state_dict(state)
    assert temporal.stem.in_channels == 24
    x = torch.randn(2, 3, 24, 40, generator=torch.Generator().manual_seed(1))
    prev = torch.randn(2, 3, 24, 40, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        torch.testing.assert_close(temporal(torch.cat([x, prev], 1)), plain(x), atol=1e-6, rtol=0)


def test_half_resolution_network_learns_through_the_shuffle():
    """Gradients reach every layer through unshuffle and shuffle: a few Adam steps fit a target residual."""
    torch.manual_seed(0)
    model = _tiny_half()
    x = torch.randn(4, 3, 16, 16)
    target = torch.nn.functional.avg_pool2d(x[:, :2], 3, 1, 1)  # a smooth function of the input, node by node
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = ((model(x) - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
