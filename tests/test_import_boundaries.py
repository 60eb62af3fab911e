"""Imports run one way (runtime <- export <- tools <- CLI) and the robot side needs no extra: read from the
source (tests/layers.py), so a wrong-way import fails here the day it is written."""
import textwrap

import pytest

from tests import layers


def test_the_tree_keeps_its_layers():
    assert layers.violations() == []


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """A small stand-in tree in the project's layout, to show the checker catching each kind of wrong import."""
    def write(name, text):
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))

    for pkg in ("ascsw", "ascsw/cli", "ascsw/bench", "runtime", "export"):
        write(f"{pkg}/__init__.py", "")
    write("ascsw/errors.py", "class AscswError(Exception):\n    pass\n")
    write("runtime/replay.py", "from ascsw.errors import AscswError\n")
    write("ascsw/bench/run.py", "from ascsw.runtime.replay import AscswError\n")
    write("ascsw/cli/bench.py", "from ascsw.bench.run import AscswError\n")
    monkeypatch.setattr(layers, "ROOT", tmp_path)
    monkeypatch.setattr(layers, "FOLDERS", {"ascsw": tmp_path / "ascsw", "ascsw.runtime": tmp_path / "runtime",
                                            "ascsw.export": tmp_path / "export"})
    return write


def test_the_stand_in_tree_is_clean(tree):
    assert layers.violations() == []


@pytest.mark.parametrize("path, text, words", [
    ("runtime/replay.py", "from ascsw.bench.run import AscswError\n", "ascsw.runtime.replay (layer 1) imports ascsw.bench.run"),
    ("ascsw/bench/run.py", "def f():\n    from ascsw.cli.bench import x\n", "imports ascsw.cli.bench (the CLI)"),
    ("runtime/replay.py", "def f():\n    import torch\n", "the runtime never needs torch or onnx"),
    ("ascsw/bench/run.py", "import onnx\n", "ascsw.bench.run (robot side) imports onnx at module level"),
    ("export/verify.py", "from ascsw.export.build import b\n", "(robot side) imports ascsw.export.build at module level"),
])
def test_a_wrong_way_import_is_caught(tree, path, text, words):
    tree(path, text)
    if path == "export/verify.py":
        tree("export/build.py", "b = 1\n")
    problems = layers.violations()
    assert any(words in p for p in problems), problems


def test_a_module_outside_every_layer_is_named(tree):
    tree("ascsw/newthing.py", "x = 1\n")
    assert any("ascsw.newthing belongs to no layer" in p for p in layers.violations())


def test_ci_checks_the_robot_side_it_lists():
    paths = layers.robot_side_paths()
    assert "runtime/node/core.py" in paths and "ascsw/cli/node.py" in paths and "export/verify.py" in paths
    assert not any(p.startswith(("ascsw/models", "ascsw/training", "export/build")) for p in paths)
