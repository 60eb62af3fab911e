import pytest

torch = pytest.importorskip("torch")

from ascsw import checkpoint  # noqa: E402
from ascsw.cli import train as train_cli  # noqa: E402
from ascsw.data.io import write_topdown  # noqa: E402
from ascsw.training.loop import TrainOptions, train  # noqa: E402


@pytest.fixture
def tiny_data(tmp_path):
    write_topdown(tmp_path / "td", 12, seed=1, size=64)
    return tmp_path / "td"


def test_train_writes_a_checkpoint_with_provenance_and_resumes(tiny_data, tmp_path, monkeypatch):
    out = tmp_path / "m.safetensors"
    opts = TrainOptions(model="ascnet", data=str(tiny_data), out=str(out), steps=4, batch=2, size=(64, 64),
                        val_every=4, save_every=2, threads=1)
    import ascsw.models.registry as reg
    import ascsw.training.loop as loop

    real = reg.create_model
    monkeypatch.setattr(reg, "create_model", lambda name, **kw: real(name, width_mult=0.25, head_channels=16, **kw))
    real_validate = loop.validate

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(loop, "validate", interrupted)  # the run dies at step 4, after saving state at step 2
    with pytest.raises(KeyboardInterrupt) as stop:
        train(opts, progress=False)
    state = out.with_name(out.name + ".state.pt")
    assert not out.exists() and torch.load(str(state), weights_only=True)["step"] == 2
    # what the CLI prints after "interrupted;" (it had said "nothing was written" beside the kept state)
    assert stop.value.kept == (f"the state at step 2 of 4 is kept in {state}: the same command resumes from it "
                               "(delete it to start afresh)")
    monkeypatch.setattr(loop, "validate", real_validate)
    prov = train(opts, progress=False)
    assert prov["steps"] == 4 and [h["step"] for h in prov["history"]] == [4]
    assert not state.exists()
    model = checkpoint.load(out)
    assert model.metadata["provenance"]["data_info"]["seed"] == 1
    assert model.config.input_size == (64, 64)


def test_cli_rejects_unknown_model_before_work(tiny_data, tmp_path, capsys):
    assert train_cli.main([str(tiny_data), "-m", "ascnett", "-o", str(tmp_path / "x.safetensors")]) == 1
    assert "available" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert train_cli.main([str(tmp_path / "empty"), "-o", str(tmp_path / "x.safetensors")]) == 1
    assert "images/ and masks/" in capsys.readouterr().err
    # a checkpoint trained at 225x225 could be written but not loaded by anything (its metadata is refused)
    assert train_cli.main([str(tiny_data), "--input-size", "225x225", "-o", str(tmp_path / "x.safetensors")]) == 1
    assert "multiples of 16 (the encoder's output stride); the nearest are 224x224" in capsys.readouterr().err
    assert not (tmp_path / "x.safetensors").exists()


def test_init_fine_tunes_from_a_checkpoint_and_keeps_its_provenance(tiny_data, tmp_path, monkeypatch):
    import ascsw.models.registry as reg

    real = reg.create_model
    monkeypatch.setattr(reg, "create_model", lambda name, **kw: real(name, width_mult=0.25, head_channels=16, **kw))
    first = tmp_path / "a.safetensors"
    train(TrainOptions(model="ascnet", data=str(tiny_data), out=str(first), steps=1, batch=2, size=(64, 64),
                       threads=1, seed=3), progress=False)  # another seed than the fine-tuning run's own init
    second = tmp_path / "b.safetensors"
    # a step too small to move anything: what comes out is what went in, the first checkpoint's weights
    prov = train(TrainOptions(model="ascnet", data=str(tiny_data), out=str(second), steps=1, batch=2, size=(64, 64),
                              threads=1, init=str(first), lr=1e-9), progress=False)
    assert prov["init"]["checkpoint"] == str(first) and prov["init"]["provenance"]["steps"] == 1
    a, b = checkpoint.load(first).state_dict(), checkpoint.load(second).state_dict()
    weights = [k for k, v in a.items() if v.is_floating_point() and "running" not in k]
    assert weights and all(torch.allclose(a[k], b[k], atol=1e-5) for k in weights)
    fresh = tmp_path / "fresh.safetensors"
    train(TrainOptions(model="ascnet", data=str(tiny_data), out=str(fresh), steps=1, batch=2, size=(64, 64),
                       threads=1, lr=1e-9), progress=False)
    c = checkpoint.load(fresh).state_dict()
    assert not any(torch.allclose(a[k], c[k], atol=1e-5) for k in weights if a[k].ndim == 4)  # without --init: other weights
    from ascsw.errors import AscswError

    with pytest.raises(AscswError, match="is a ascnet checkpoint, not deeplabv3plus"):
        train(TrainOptions(model="deeplabv3plus_mobilenetv2", data=str(tiny_data), out=str(tmp_path / "c.safetensors"),
                           steps=1, batch=2, size=(64, 64), threads=1, init=str(first)), progress=False)


def test_a_state_left_by_another_run_is_refused_with_what_to_do(tiny_data, tmp_path):
    from ascsw.errors import AscswError

    out = tmp_path / "m.safetensors"
    state = out.with_name(out.name + ".state.pt")
    torch.save({"model_name": "ascnet", "steps": 7}, str(state))  # an interrupted 7-step run's
    opts = TrainOptions(model="ascnet", data=str(tiny_data), out=str(out), steps=4, batch=2, size=(64, 64), threads=1)
    with pytest.raises(AscswError) as err:
        train(opts, progress=False)
    message = str(err.value)
    assert str(state) in message and "7 steps" in message and "delete it" in message and "--steps" in message
    assert "--state" not in message  # the CLI has no such option
    assert state.exists() and not out.exists()  # nothing of the earlier run lost


@pytest.mark.parametrize("content", [b"", b"\x80\x04garbage", "a list", "a foreign dict"])
def test_a_damaged_state_is_one_message_naming_it(tiny_data, tmp_path, capsys, content):
    """An adversarial pass: an empty, garbage or foreign OUT.state.pt had been an EOFError, UnpicklingError or
    KeyError traceback."""
    out = tmp_path / "m.safetensors"
    state = out.with_name(out.name + ".state.pt")
    if content == "a list":
        torch.save([1, 2], str(state))
    elif content == "a foreign dict":
        torch.save({"model_name": "ascnet", "steps": 1}, str(state))  # no model, optimiser or step
    else:
        state.write_bytes(content)
    rc = train_cli.main([str(tiny_data), "-o", str(out), "--steps", "1", "--batch", "2", "--input-size", "64x64",
                         "--threads", "1", "-q"])
    err = capsys.readouterr().err
    assert rc == 1 and str(state) in err and "delete it to start afresh" in err and "Traceback" not in err, err
    assert state.exists() and not out.exists()
