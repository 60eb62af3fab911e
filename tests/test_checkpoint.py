import pickle

import pytest

torch = pytest.importorskip("torch")

from ascsw import checkpoint  # noqa: E402
from ascsw.cli import info as info_cli  # noqa: E402
from ascsw.errors import AscswError  # noqa: E402
from ascsw.models import create_model  # noqa: E402
from tests.conftest import TINY  # noqa: E402


def test_round_trip_keeps_weights_config_and_provenance(tiny_model, tmp_path):
    path = tmp_path / "m.safetensors"
    checkpoint.save(tiny_model, path, threshold=0.4, provenance={"seed": 3, "steps": 10},
                    metrics={"val_cable_iou": 0.5})
    loaded = checkpoint.load(path)
    assert not loaded.training
    assert loaded.config.architecture == "ascnet" and loaded.config.options["width_mult"] == 0.25
    assert loaded.config.threshold == 0.4 and loaded.config.mean == tiny_model.config.mean
    assert loaded.metadata["provenance"] == {"seed": 3, "steps": 10}
    assert loaded.load_report.exact
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), tiny_model(x), rtol=0, atol=0)


def test_half_storage_is_close(tiny_model, tmp_path):
    path = tmp_path / "h.safetensors"
    checkpoint.save(tiny_model, path, half=True)
    loaded = checkpoint.load(path)
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), tiny_model(x), rtol=0.05, atol=0.05)


def test_bare_state_dict_with_module_prefix_imports_with_report(tiny_model, tmp_path):
    path = tmp_path / "bare.pt"
    torch.save({"module." + k: v for k, v in tiny_model.state_dict().items()}, path)
    with pytest.raises(AscswError, match="bare state_dict"):
        checkpoint.load(path)
    loaded = checkpoint.load(path, architecture="ascnet", **TINY)
    assert loaded.load_report.exact and loaded.load_report.stripped_prefix == "module."


def test_wrong_architecture_is_reported_precisely(tiny_model, tmp_path):
    path = tmp_path / "bare.pt"
    torch.save({"state_dict": tiny_model.state_dict()}, path)
    with pytest.raises(AscswError, match=r"does not fit the model: .*unexpected \(head\.branches\.1\.1\.horizontal"):
        checkpoint.load(path, architecture="deeplabv3plus_mobilenetv2", **TINY)
    partial = checkpoint.load(path, architecture="deeplabv3plus_mobilenetv2", strict=False, **TINY)
    assert partial.load_report.unexpected and any(k.startswith("ca.") for k in partial.load_report.unexpected)
    with pytest.raises(AscswError, match=r"of another shape"):
        checkpoint.load(path, architecture="ascnet", width_mult=0.5, head_channels=32)


class _Exploit:
    def __init__(self, sentinel):
        self.sentinel = sentinel

    def __reduce__(self):
        return (exec, (f"open({str(self.sentinel)!r}, 'w').write('pwned')",))


@pytest.mark.parametrize("protocol, name", [("zip", "evil.pt"), ("legacy", "evil.pt"), ("legacy-4", "evil.pt"),
                                            # torch.load hands a path so named to safetensors, which had failed with
                                            # a traceback: the file is now read as what it is
                                            ("zip", "evil.safetensors"), ("legacy", "evil.safetensors")])
def test_code_carrying_checkpoint_is_refused_and_never_runs(tmp_path, protocol, name, capsys):
    sentinel = tmp_path / "ran"
    path = tmp_path / name
    payload = {"state_dict": {"w": torch.zeros(1)}, "hook": _Exploit(sentinel)}
    if protocol == "zip":
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=4 if protocol == "legacy-4" else 2))
    with pytest.raises(AscswError, match="refused"):
        checkpoint.load(path, architecture="ascnet")
    assert info_cli.main([str(path), "--arch", "ascnet"]) == 1
    err = capsys.readouterr().err
    assert "refused" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not sentinel.exists()


@pytest.mark.parametrize("damage, message", [
    ("empty", "empty file"),
    ("truncated", "truncated"),
    ("garbage", "neither a safetensors nor a PyTorch"),
    ("truncated_zip", "truncated or corrupt"),
    ("missing", "does not exist"),
])
def test_bad_files_get_one_clear_message(tiny_checkpoint, tmp_path, damage, message, capsys):
    data = tiny_checkpoint.read_bytes()
    bad = tmp_path / f"{damage}.bin"
    if damage == "empty":
        bad.write_bytes(b"")
    elif damage == "truncated":
        bad.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        bad.write_bytes(b"hello world, not a model" * 10)
    elif damage == "truncated_zip":
        good = tmp_path / "good.pt"
        torch.save({"w": torch.zeros(100)}, good)
        bad.write_bytes(good.read_bytes()[:300])
    with pytest.raises(AscswError, match=message):
        checkpoint.load(bad, architecture="ascnet")
    assert info_cli.main([str(bad), "--arch", "ascnet"]) == 1
    err = capsys.readouterr().err
    assert message in err and str(bad) in err and "Traceback" not in err


@pytest.mark.parametrize("artifact, says", [("model.ts", "a TorchScript model"), ("model.pt2", "a torch.export model")])
def test_an_exported_model_given_as_a_checkpoint_is_named_so(tiny_bundle, tmp_path, artifact, says, capsys):
    """torch.load's own refusals of these read as a corrupt file."""
    given = tmp_path / "model.pt"
    given.write_bytes((tiny_bundle / artifact).read_bytes())
    assert info_cli.main([str(given), "--arch", "ascnet"]) == 1
    err = capsys.readouterr().err
    assert f"{given}: {says}" in err and "not a checkpoint" in err and "corrupt" not in err, err


def _torchvision_mobilenet_v2_state_dict(width_mult=1.0):
    """torchvision's mobilenet_v2 keys and shapes, written out independently of ascsw's module code."""
    def div8(v):
        n = max(8, int(v + 4) // 8 * 8)
        return n + 8 if n < 0.9 * v else n

    sd = {}

    def bn(prefix, c):
        sd.update({f"{prefix}.weight": torch.rand(c), f"{prefix}.bias": torch.rand(c),
                   f"{prefix}.running_mean": torch.rand(c), f"{prefix}.running_var": torch.rand(c) + 0.5,
                   f"{prefix}.num_batches_tracked": torch.tensor(7)})

    cin = div8(32 * width_mult)
    sd["features.0.0.weight"] = torch.randn(cin, 3, 3, 3)
    bn("features.0.1", cin)
    i = 1
    for t, c, n, s in [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1),
                       (6, 160, 3, 2), (6, 320, 1, 1)]:
        cout = div8(c * width_mult)
        for _ in range(n):
            hid = cin * t
            p = f"features.{i}.conv"
            j = 0
            if t != 1:
                sd[f"{p}.0.0.weight"] = torch.randn(hid, cin, 1, 1)
                bn(f"{p}.0.1", hid)
                j = 1
            sd[f"{p}.{j}.0.weight"] = torch.randn(hid, 1, 3, 3)
            bn(f"{p}.{j}.1", hid)
            sd[f"{p}.{j + 1}.weight"] = torch.randn(cout, hid, 1, 1)
            bn(f"{p}.{j + 2}", cout)
            cin, i = cout, i + 1
    last = div8(1280 * max(1.0, width_mult))
    sd["features.18.0.weight"] = torch.randn(last, cin, 1, 1)
    bn("features.18.1", last)
    sd["classifier.1.weight"] = torch.randn(1000, last)
    sd["classifier.1.bias"] = torch.randn(1000)
    return sd


def test_torchvision_state_dict_loads_exactly_into_the_backbone(tmp_path):
    sd = _torchvision_mobilenet_v2_state_dict()
    assert len(sd) == 314
    path = tmp_path / "mobilenet_v2.pth"
    torch.save(sd, path)
    model = create_model("ascnet", backbone_weights=str(path))
    report = model.backbone_load_report
    assert len(report.used) == 306 and sorted(report.skipped)[0].startswith("classifier")
    assert len(report.skipped) == 8 and not report.missing and not report.mismatched and not report.unexpected
    own = model.backbone.state_dict()
    for key in report.used:
        torch.testing.assert_close(own[key], sd[key].to(own[key].dtype), rtol=0, atol=0)


def test_torchvision_state_dict_of_another_width_is_refused_with_shapes(tmp_path):
    path = tmp_path / "mobilenet_v2_050.pth"
    torch.save(_torchvision_mobilenet_v2_state_dict(0.5), path)
    with pytest.raises(AscswError, match=r"features\.0\.0\.weight: file \(16, 3, 3, 3\) vs model \(32, 3, 3, 3\)"):
        create_model("ascnet", backbone_weights=str(path))
