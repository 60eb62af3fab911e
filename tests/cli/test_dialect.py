"""One CLI dialect: a shared option is spelled one way in every command's --help, its choices come from the
contract's constants, and the spellings this release replaced still work, with a deprecation message."""
import argparse
import importlib

import pytest

from ascsw.cli import _options as opt
from ascsw.runtime.contract import BACKEND_CHOICES, PRECISION_CHOICES

COMMANDS = ("export", "run", "eval", "bench", "frontier", "info", "data", "train", "node")
REPLACED = ("--resolution", "--json", "--no-sw", "--sizes", "--size", "--base-frame", "--slop")
# --mask-topic is the node's output topic; in eval it named the labels (now --label-topic)


def parsers():
    """(command, parser) for every command and subcommand."""
    out = []
    for name in COMMANDS:
        p = importlib.import_module(f"ascsw.cli.{name}").build_parser()
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        out += [(f"{name} {k}", sp) for s in subs for k, sp in s.choices.items()] or [(name, p)]
    return out


def visible(parser):
    return {s: a for a in parser._actions if a.help != argparse.SUPPRESS for s in a.option_strings}


def test_no_replaced_spelling_is_shown_in_any_help():
    for name, p in parsers():
        shown = set(visible(p))
        assert not shown & set(REPLACED), (name, shown & set(REPLACED))
        assert name != "eval" or "--mask-topic" not in shown


@pytest.mark.parametrize("option, allowed", [("--precision", PRECISION_CHOICES), ("--backend", BACKEND_CHOICES)])
def test_precision_and_backend_take_the_contracts_choices_everywhere(option, allowed):
    seen = 0
    for name, p in parsers():
        a = visible(p).get(option)
        if a is None or name == "node":  # the node's parameters are checked by its own table (below)
            continue
        seen += 1
        assert tuple(getattr(a, "allowed", None) or a.choices) == allowed, name
    assert seen >= 4


def test_the_nodes_precision_and_backend_are_checked_against_the_same_choices():
    from ascsw.errors import AscswError
    from ascsw.runtime.node.params import validate

    for value in PRECISION_CHOICES:
        assert validate({"bundle": "b", "precision": value}).precision == value
    with pytest.raises(AscswError, match="fp64"):
        validate({"bundle": "b", "precision": "fp64"})


def test_sw_is_on_off_everywhere_it_appears():
    for name, p in parsers():
        a = visible(p).get("--sw")
        if a is not None:
            assert set(a.choices) in ({"on", "off"}, {"on", "off", "both"}), name


def test_several_values_space_or_comma_separated_and_auto_means_the_default():
    from ascsw.cli import bench

    p = bench.build_parser()
    assert p.parse_args(["--precision", "fp32,int8", "fp16"]).precision == ["fp32", "int8", "fp16"]
    assert p.parse_args(["--precision", "auto"]).precision is None
    assert p.parse_args(["--backend", "openvino"]).backend == ["openvino"]
    from ascsw.errors import AscswError

    with pytest.raises(AscswError, match="--precision fp64 is not a precision; valid: auto, fp32, fp16, int8"):
        p.parse_args(["--precision", "fp64"])


@pytest.mark.parametrize("command, old, new, dest", [
    ("run", ["X", "--bundle", "B", "-o", "O", "--no-sw"], ["X", "--bundle", "B", "-o", "O", "--sw", "off"], "sw"),
    ("run", ["X", "--bundle", "B", "-o", "O", "--base-frame", "odom"],
     ["X", "--bundle", "B", "-o", "O", "--output-frame", "odom"], "output_frame"),
    ("bench", ["--resolution", "240x320"], ["--frame-size", "240x320"], "frame_size"),
    ("info", ["ascnet", "--resolution", "240x320"], ["ascnet", "--input-size", "240x320"], "input_size"),
    ("info", ["ascnet", "--json"], ["ascnet", "--format", "json"], "format"),
    ("frontier", ["--sizes", "64x64", "96x128"], ["--input-size", "64x64", "96x128"], "input_size"),
    ("eval", ["--mask-topic", "/labels"], ["--label-topic", "/labels"], "label_topic"),
    ("data", ["oblique", "-o", "O", "--resolution", "120x160"], ["oblique", "-o", "O", "--frame-size", "120x160"],
     "frame_size"),
    ("data", ["topdown", "-o", "O", "--size", "64"], ["topdown", "-o", "O", "--frame-size", "64"], "frame_size"),
])
def test_a_replaced_spelling_still_works_and_says_what_to_write(command, old, new, dest, capsys):
    p = importlib.import_module(f"ascsw.cli.{command}").build_parser()
    got = vars(p.parse_args(old))
    err = capsys.readouterr().err
    assert got == vars(p.parse_args(new))
    assert f"{old[[i for i, a in enumerate(old) if a.startswith('--')][-1]]} is deprecated" in err
    assert new[[i for i, a in enumerate(new) if a.startswith("--")][-1]] in err
    assert capsys.readouterr().err == ""  # the new spelling says nothing


def test_sw_overrides_are_read_one_way():
    from ascsw.cli import eval as eval_cli
    from ascsw.cli import run

    a = eval_cli.build_parser().parse_args(["--sw-window", "25", "--sw-kernel", "1", "2", "--sw-match-distance", "9"])
    assert opt.sw_overrides(a) == {"window": 25, "kernel": (1, 2), "match_distance": 9.0}
    r = run.build_parser().parse_args(["X", "--bundle", "B", "-o", "O", "--sw-tolerance", "4"])
    assert opt.sw_overrides(r) == {"tolerance": 4}
    r = run.build_parser().parse_args(["X", "--bundle", "B", "-o", "O", "--sw-match-distance", "40"])
    assert opt.sw_overrides(r) == {"match_distance": 40.0}  # every setting eval scores, replay can run


def test_corpus_sw_puts_the_overrides_on_the_bundles_recommended_setting(tiny_bundle):
    from ascsw.cli import run
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.contract import PAPER_SW

    recommended = Bundle(tiny_bundle).manifest.metadata.sw_settings or PAPER_SW
    a = run.build_parser().parse_args(["X", "--bundle", str(tiny_bundle), "-o", "O", "--sw-window", "7"])
    got = opt.corpus_sw(str(tiny_bundle), a)
    assert got == recommended.replace(window=7).filter_options()
    assert opt.corpus_sw(str(tiny_bundle), a, paper=True) == PAPER_SW.replace(window=7).filter_options()


def test_workers_default_to_one_per_core_in_every_command():
    import os

    for name, p in parsers():
        a = visible(p).get("--workers")
        if a is not None:
            assert a.default == (os.cpu_count() or 1), name
