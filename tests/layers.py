"""The layers of the tree and the robot side, in one place: the import-boundary test reads them, and CI lists the
robot side's files from them for its minimum-Python check (`python -m tests.layers robot-side`).

Imports run one way: runtime <- export <- tools <- CLI. A module may import its own layer and those below it.
The robot side is what runs on a robot's Python 3.8 with `pip install ascsw` and no extras: it never imports
torch, onnx, onnxscript or onnxslim at module level, and the runtime layer never imports them at all.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

ROOT = Path(__file__).resolve().parents[1]
# the source folders of the namespace (pyproject's package-dir)
FOLDERS = {"ascsw": ROOT / "ascsw", "ascsw.export": ROOT / "export", "ascsw.runtime": ROOT / "runtime",
           "ascsw.profiles": ROOT / "profiles"}

# rank of each top-level part; a module may import ranks <= its own
LAYERS: Dict[str, int] = {
    "ascsw": 0, "ascsw.errors": 0, "ascsw.fsutil": 0, "ascsw.progress": 0,
    "ascsw.runtime": 1, "ascsw.profiles": 1,
    "ascsw.data": 2,
    "ascsw.models": 3, "ascsw.weights": 3, "ascsw.checkpoint": 3, "ascsw.training": 3, "ascsw.export": 3,
    "ascsw.checkpoints": 3,
    "ascsw.bench": 4, "ascsw.frontier": 4, "ascsw.corpus": 4, "ascsw.evaluation": 4, "ascsw.bundles": 4,
    "ascsw.testbeds": 4, "ascsw.cluster": 4,
    "ascsw.cli": 5,
}
RUNTIME_RANK, CLI_RANK = 1, 5
TORCH_SIDE = ("torch", "torchvision", "onnx", "onnxscript", "onnxslim", "safetensors")

# what runs on the robot (Python 3.8, no extras): module prefixes
ROBOT_SIDE = ("ascsw.runtime", "ascsw.profiles", "ascsw.errors", "ascsw.fsutil", "ascsw.progress", "ascsw.data",
              "ascsw.bench", "ascsw.corpus", "ascsw.evaluation", "ascsw.bundles", "ascsw.cluster", "ascsw.cli._common",
              "ascsw.cli._options", "ascsw.cli._corpus", "ascsw.cli.bench", "ascsw.cli.run", "ascsw.cli.eval",
              "ascsw.cli.export", "ascsw.cli.info", "ascsw.cli.node", "ascsw.export.verify",
              "ascsw.export.archive_audit", "ascsw.export.parity", "ascsw.export.runners")
ROBOT_SIDE_EXACT = ("ascsw", "ascsw.cli")  # ascsw/__init__.py and ascsw/cli/__init__.py themselves


def modules() -> Iterator[Tuple[str, Path]]:
    for pkg, folder in FOLDERS.items():
        for f in sorted(folder.rglob("*.py")):
            parts = [p for p in f.relative_to(folder).with_suffix("").parts if p != "__init__"]
            if pkg == "ascsw" and parts and f"ascsw.{parts[0]}" in FOLDERS:
                continue  # a mapped folder's name inside ascsw/ would be a shadow, not a module
            yield ".".join([pkg] + parts), f


def rank(module: str) -> Optional[int]:
    """The layer of a module: its longest prefix in LAYERS (``ascsw`` itself only for the package's __init__)."""
    parts = module.split(".")
    for n in range(len(parts), 1 if len(parts) > 1 else 0, -1):
        r = LAYERS.get(".".join(parts[:n]))
        if r is not None:
            return r
    return None


def imports(path: Path) -> Iterator[Tuple[str, int, bool]]:
    """(imported module, line, at module level) for every absolute import in the file."""
    tree = ast.parse(path.read_text(), str(path))
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno, id(node) in top
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, node.lineno, id(node) in top
            for a in node.names:  # `from ascsw import cli` imports ascsw.cli
                yield f"{node.module}.{a.name}", node.lineno, id(node) in top


def is_robot_side(module: str) -> bool:
    return module in ROBOT_SIDE_EXACT or any(module == p or module.startswith(p + ".") for p in ROBOT_SIDE)


def violations() -> List[str]:
    known = {m for m, _ in modules()}
    out = []
    for module, path in modules():
        mine = rank(module)
        if mine is None:
            out.append(f"{path}: module {module} belongs to no layer (add it to tests/layers.py LAYERS)")
            continue
        seen = set()
        for target, line, top_level in imports(path):
            target = _known(target, known) if target.startswith("ascsw") else target
            if (target, line) in seen:
                continue
            seen.add((target, line))
            where = f"{path.relative_to(ROOT)}:{line}"
            root = target.split(".")[0]
            if root in TORCH_SIDE:
                if mine <= RUNTIME_RANK:
                    out.append(f"{where}: {module} (runtime layer) imports {target}: the runtime never needs torch or onnx")
                elif is_robot_side(module) and top_level:
                    out.append(f"{where}: {module} (robot side) imports {target} at module level")
                continue
            if root != "ascsw" or target not in known and not any(target.startswith(k + ".") for k in known):
                continue
            if top_level and is_robot_side(module) and not is_robot_side(target):
                out.append(f"{where}: {module} (robot side) imports {target} at module level, which is not robot "
                           "side (it needs an extra): import it where it is used")
            theirs = rank(target)
            if theirs is None or theirs <= mine:
                continue
            kind = "the CLI" if theirs == CLI_RANK else f"layer {theirs}"
            out.append(f"{where}: {module} (layer {mine}) imports {target} ({kind}): imports run one way, "
                       "runtime <- export <- tools <- CLI")
    return out


def _known(target: str, known) -> str:
    """The module an import names (``from ascsw.runtime import Pipeline`` names ascsw.runtime)."""
    parts = target.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in known:
            return ".".join(parts[:n])
    return target


def robot_side_paths() -> List[str]:
    return sorted(str(p.relative_to(ROOT)) for m, p in modules() if is_robot_side(m))


if __name__ == "__main__":
    if sys.argv[1:] == ["robot-side"]:
        print("\n".join(robot_side_paths()))
    else:
        problems = violations()
        print("\n".join(problems) or "imports run one way")
        raise SystemExit(1 if problems else 0)
