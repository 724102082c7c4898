"""narrow.py: a U-Net's weights mapped onto a narrower one (issue 14, point 2)."""
import pytest
import torch

from foam_warp.denoise.model import build_model, network_config
from foam_warp.denoise.narrow import _layers, narrow_state

SOURCE = dict(kernel=3, channels=(8, 8), convs=(2, 2), decoder_channels=(8, 8), decoder_convs=(1, 2))


def _kill(model, layer, channels):
    """Channels `channels` of `layer`'s output are 0 for every input (zero weights and bias)."""
    conv = model.get_submodule(layer.name)
    with torch.no_grad():
        if layer.transposed:
            conv.weight[:, channels] = 0
        else:
            conv.weight[channels] = 0
        conv.bias[channels] = -1.0 if not layer.transposed else 0.0  # ReLU(-1) = 0 as well


@pytest.mark.parametrize("temporal", [False, True])
def test_dropping_dead_channels_computes_the_same(temporal):
    torch.manual_seed(0)
    source = network_config("unet", "compact", temporal=temporal, **SOURCE)
    target = source.replace(channels=(4, 8), decoder_channels=(8, 4))
    model = build_model(source)
    torch.nn.init.normal_(model.head.weight, std=0.1)
    layers, widths = _layers(source)
    _, narrow_widths = _layers(target)
    g = torch.Generator().manual_seed(1)
    for layer in layers:
        if layer.out_group >= 0 and narrow_widths[layer.out_group] < widths[layer.out_group]:
            dead = torch.randperm(widths[layer.out_group], generator=g)[:widths[layer.out_group] - narrow_widths[layer.out_group]]
            _kill(model, layer, dead)
    small = build_model(target)
    small.load_state_dict(narrow_state(source, model.state_dict(), target), strict=True)
    x = torch.randn(2, source.in_channels, 16, 24)
    with torch.no_grad():
        want, got = model.eval()(x), small.eval()(x)
    assert want.abs().max() > 1e-3
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_live_channels_are_kept_before_dead_ones():
    torch.manual_seed(0)
    source = network_config("unet", "compact", **SOURCE)
    model = build_model(source)
    layers, _ = _layers(source)
    _kill(model, layers[0], [0, 2, 5, 7])  # the stem's channels 1, 3, 4, 6 stay live
    narrow = narrow_state(source, model.state_dict(), source.replace(channels=(4, 8)))
    torch.testing.assert_close(narrow["stem.weight"], model.stem.weight.detach()[[1, 3, 4, 6]])


def test_topology_changes_and_widening_are_refused():
    source = network_config("unet", "compact", **SOURCE)
    with pytest.raises(ValueError, match="convs"):
        narrow_state(source, {}, source.replace(convs=(2, 1)))
    with pytest.raises(ValueError, match="widen"):
        narrow_state(source, {}, source.replace(channels=(16, 8)))
    with pytest.raises(ValueError, match="temporal"):
        narrow_state(source, {}, source.replace(temporal=True))


def test_shallow_state_is_the_source_without_its_deepest_levels():
    """With the dropped levels' up-convolution at zero in the source, dropping them changes nothing."""
    from foam_warp.denoise.narrow import shallow_state

    torch.manual_seed(0)
    source = network_config("unet", "compact", kernel=3, channels=(8, 8, 8), convs=(2, 1, 2),
                            decoder_channels=(8, 8, 8), decoder_convs=(2, 1, 2), temporal=True)
    target = source.replace(channels=(8, 8), convs=(2, 1), decoder_channels=(8, 8), decoder_convs=(1, 2))
    model = build_model(source)
    torch.nn.init.normal_(model.head.weight, std=0.1)
    with torch.no_grad():  # what the deepest level hands up is zero: up.1 reads it
        model.up[1].weight.zero_()
        model.up[1].bias.zero_()
    small = build_model(target)
    small.load_state_dict(shallow_state(source, model.state_dict(), target), strict=True)
    assert float(small.up[0].weight.abs().max()) == 0.0
    x = torch.randn(1, source.in_channels, 16, 24)
    with torch.no_grad():
        torch.testing.assert_close(small.eval()(x), model.eval()(x), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="not the first 2 levels"):
        shallow_state(source, model.state_dict(), target.replace(convs=(2, 2)))


def test_preset_state_picks_dropping_or_narrowing_and_keeps_the_normalisation():
    """compact narrows to every smaller preset (the shipped compact3 came so from the temporal compact)."""
    from foam_warp.denoise.narrow import preset_state

    source = network_config("unet", "compact", temporal=True, d_scale=0.7)
    state = build_model(source).state_dict()
    for preset in ("compact4", "compact3", "slim", "slimmer"):
        config, narrow = preset_state(source, state, preset)
        assert config.preset == preset and config.temporal and config.d_scale == 0.7
        build_model(config).load_state_dict(narrow, strict=True)
    with pytest.raises(ValueError, match="levels"):
        preset_state(network_config("unet", "compact3"), {}, "compact")
