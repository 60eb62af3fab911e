import pytest

pytest.importorskip("torch")

from ascsw.cli import info  # noqa: E402
from ascsw.cli import main as umbrella


@pytest.mark.parametrize("name, flops", [("deeplabv3plus_mobilenetv2", "6.34 G"), ("ascnet", "6.36 G")])
def test_info_prints_the_paper_flops(name, flops, capsys):
    assert info.main([name, "--input-size", "224x224"]) == 0
    out = capsys.readouterr().out
    assert f"FLOPs (2 x MACs): {flops}" in out and "as the paper counts" in out and "decoder.fuse" in out


def test_info_json_and_other_resolution(capsys):
    import json

    assert info.main(["ascnet", "--input-size", "480x640", "--format", "json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["input_size"] == [480, 640] and s["flops"] > 6.36e9 * 6


def test_bad_resolution_and_umbrella_command(capsys):
    assert info.main(["ascnet", "--input-size", "big"]) == 1
    assert "HEIGHTxWIDTH" in capsys.readouterr().err
    assert umbrella.main(["info", "--list"]) == 0
    assert "ascnet_spaspp" in capsys.readouterr().out
    assert umbrella.main(["inf"]) == 2  # a typo had printed only the usage line
    assert "no command 'inf'; one of info, data" in capsys.readouterr().err
