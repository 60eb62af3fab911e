"""ascsw: the ASC-SW cable detector from research checkpoint to robot.

`import ascsw` stays light (no torch): the runtime side (`ascsw.runtime`, `ascsw-bench`) runs on robots that
have only numpy, OpenCV and onnxruntime. torch-backed parts (`ascsw.models`, `ascsw.checkpoint`,
`ascsw.export`, training) are imported on demand.
"""
import importlib.abc
import importlib.util
import sys
from pathlib import Path

from ascsw.errors import AscswError

__version__ = "0.1.0"
__all__ = ["AscswError", "__version__"]

# pyproject.toml maps these top-level folders of the source tree into the namespace (ascsw.export = export/, ...)
MAPPED_FOLDERS = {"export": "export", "runtime": "runtime", "profiles": "profiles"}


class _CheckoutFinder(importlib.abc.MetaPathFinder):
    """In a source checkout, a Python started in the repo root imports this folder as `ascsw` (it shadows the
    installed package), and the mapped folders beside it are not inside it; this finds them there, and only
    them, so that `import ascsw.runtime` works from the checkout with a normal or an editable install."""

    def __init__(self, root: Path):
        self.root = root

    def find_spec(self, name, path=None, target=None):
        parts = name.split(".")
        if len(parts) != 2 or parts[0] != __name__ or parts[1] not in MAPPED_FOLDERS:
            return None
        folder = self.root / MAPPED_FOLDERS[parts[1]]
        return importlib.util.spec_from_file_location(name, str(folder / "__init__.py"),
                                                      submodule_search_locations=[str(folder)])


def _install_checkout_finder() -> None:
    here = Path(__file__).resolve().parent
    root = here.parent
    if (here / "runtime").is_dir() or not (root / "pyproject.toml").is_file():
        return  # an installed package: the mapped folders are inside it
    if all((root / f / "__init__.py").is_file() for f in MAPPED_FOLDERS.values()):
        if not any(isinstance(f, _CheckoutFinder) for f in sys.meta_path):
            sys.meta_path.insert(0, _CheckoutFinder(root))


_install_checkout_finder()
