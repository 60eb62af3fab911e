import pytest

torch = pytest.importorskip("torch")

from ascsw.errors import AscswError  # noqa: E402
from ascsw.models import create_model, list_models  # noqa: E402
from tests.conftest import TINY  # noqa: E402


def test_registry_has_the_paper_models():
    names = set(list_models())
    assert {"ascnet", "deeplabv3plus_mobilenetv2", "ascnet_noca", "ascnet_aspp", "ascnet_dapp",
            "ascnet_spaspp"} <= names


@pytest.mark.parametrize("name", ["ascnet", "deeplabv3plus_mobilenetv2", "ascnet_dapp", "ascnet_spaspp"])
@pytest.mark.parametrize("size", [(224, 224), (96, 160), (120, 200)])
def test_output_is_logits_at_input_size(name, size):
    torch.manual_seed(0)
    model = create_model(name, **TINY).eval()
    a, b = torch.randn(1, 3, *size), torch.randn(1, 3, *size)
    with torch.no_grad():
        y, y2 = model(a), model(b)
        y_again = model(a)
    assert y.shape == (1, 2, *size) and torch.isfinite(y).all()
    # logits of the image: they vary across it and with it, and the same image gives the same logits
    assert y.std(dim=(2, 3)).min() > 0 and not torch.allclose(y, y2) and torch.equal(y, y_again)
    # and the decoder's classifier is what produces them: zeroing it zeroes them (up to its bias)
    model.decoder.classifier.weight.data.zero_()
    with torch.no_grad():
        flat = model(a)
    assert torch.allclose(flat, model.decoder.classifier.bias.view(1, -1, 1, 1).expand_as(flat))


def test_output_stride_8_and_single_channel():
    model = create_model("ascnet", output_stride=8, num_classes=1, **TINY)
    with torch.no_grad():
        low, high = model.backbone(torch.randn(1, 3, 64, 64))
    assert low.shape[-1] == 16 and high.shape[-1] == 8
    assert model(torch.randn(1, 3, 64, 64)).shape == (1, 1, 64, 64)
    assert model.config.classes == ("cable",) and model.config.cable_channel == 0


def test_output_stride_16_dilates_the_last_stages():
    enc = create_model("ascnet").backbone
    dw = {i: enc.features[i].conv[-3][0] for i in range(14, 18)}
    assert dw[14].stride == (1, 1) and dw[14].dilation == (1, 1)
    assert all(dw[i].dilation == (2, 2) and dw[i].padding == (2, 2) for i in (15, 16, 17))


def test_strip_convs_are_depthwise_and_dilated():
    head = create_model("ascnet").head
    strips = [b[1] for b in head.branches[1:]]
    for strip, rate in zip(strips, (6, 12, 18)):
        assert strip.horizontal.groups == 256 and strip.horizontal.kernel_size == (1, 21)
        assert strip.horizontal.dilation == (1, rate) and strip.horizontal.padding == (0, 10 * rate)
        assert strip.vertical.kernel_size == (21, 1) and strip.vertical.padding == (10 * rate, 0)


def test_channel_attention_parameter_count():
    ca = create_model("ascnet").ca
    assert sum(p.numel() for p in ca.parameters()) == 65_792


def test_bad_input_names_the_fix():
    model = create_model("ascnet", **TINY)
    with pytest.raises(ValueError, match="add a batch dimension"):
        model(torch.randn(3, 64, 64))


def test_unknown_model_and_option_are_user_errors():
    with pytest.raises(AscswError, match="available: .*ascnet"):
        create_model("ascnt")
    with pytest.raises(AscswError, match="output_stride"):
        create_model("ascnet", output_stride=32)


@pytest.mark.parametrize("option, value", [("width_mult", 1000), ("width_mult", 0), ("head_channels", 1 << 20),
                                           ("head_channels", True), ("strip_length", 2.5), ("strip_length", -1)])
def test_options_that_size_the_weights_are_bounded(option, value):
    """A checkpoint's config is read from a file: width_mult 1000 had asked for 6 GB in one layer, then a
    traceback; refused before any layer is made."""
    with pytest.raises(AscswError, match=f"{option} must be"):
        create_model("ascnet", **{option: value})
