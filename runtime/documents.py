"""JSON and TOML documents (and .npz archives) read with limits: the one way every reader parses a document it did
not write itself.

Python's parsers recurse once per level of nesting, so a document of 100,000 brackets ends in a RecursionError
traceback (or worse, with a raised recursion limit, a crash) before any schema check runs. Here a document is
refused, with one AscswError naming it, when it is larger than its kind may be (checked before it is read) or
nested deeper than ``MAX_DOCUMENT_DEPTH`` (checked on the text, before the parser runs: brackets outside
strings are counted, which for JSON and TOML is exactly the nesting the parser would recurse into; dotted TOML
keys and table headers nest without brackets, so the parsed result is measured too, without recursion). JSON
objects with a key twice are refused: parsers disagree on which one wins, so the document means two things.
"""
from __future__ import annotations

import json
import os
import re
import stat
import sys
from pathlib import Path
from typing import Any, Dict, List, Tuple, Union

from ascsw.errors import AscswError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.8-3.10 on the robot
    import tomli as tomllib

from ascsw.runtime.limits import (
    MAX_DOCUMENT_DEPTH,
    MAX_JSON_BYTES,
    MAX_MANIFEST_BYTES,
    MAX_METADATA_BYTES,
    MAX_TOML_BYTES,
)

MAX_DEPTH = MAX_DOCUMENT_DEPTH
__all__ = ["MAX_DEPTH", "MAX_JSON_BYTES", "MAX_MANIFEST_BYTES", "MAX_METADATA_BYTES", "MAX_TOML_BYTES",
           "load_json", "read_json", "load_toml", "read_toml", "read_limited", "check_npz", "what_is",
           "check_input_file"]

_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.S)
# TOML: multi-line strings first, then one-line strings, then comments (a '#' inside a string is not one)
_TOML_SKIP = re.compile(r'"""(?:[^\\]|\\.)*?"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*', re.S)


def _mib(n: int) -> str:
    return f"{n / (1 << 20):.0f} MiB" if n >= 1 << 20 else f"{n} bytes"


_NOT_BRACKETS = bytes(c for c in range(256) if c not in b"[]{}")


def _depth_of_brackets(data: bytes) -> int:
    """The deepest nesting of the brackets in ``data``, every other byte ignored."""
    import numpy as np

    b = np.frombuffer(data.translate(None, _NOT_BRACKETS), np.uint8)
    if not b.size:
        return 0
    return int(np.cumsum(np.where((b == 0x5B) | (b == 0x7B), 1, -1).astype(np.int32)).max())


def _bracket_depth(text: str, skip: "re.Pattern[str]") -> int:
    """The deepest nesting of [ and { outside strings (and comments): what a recursive parser would reach (an
    upper bound for text that is not valid, which the parser refuses anyway). Counting every bracket, strings
    included, is an upper bound that settles almost every document without the slower exact count."""
    bound = _depth_of_brackets(text.encode("utf-8", errors="replace"))
    if bound <= MAX_DEPTH:
        return bound
    return _depth_of_brackets(skip.sub("", text).encode("utf-8", errors="replace"))


def _longest_dotted_key(text: str) -> int:
    """The most parts of a dotted TOML key (``a.b.c`` or a ``[a.b.c]`` header) in text without strings and
    comments: tomllib nests one table per part and takes time quadratic in their number (45 s for 30,000)."""
    return max((seg.count(".") + 1 for seg in re.split(r"[^\w .\t-]", text)), default=0)


def _value_depth(value: Any) -> int:
    """The nesting of a parsed document, measured without recursion."""
    deepest = 0
    stack: List[Tuple[Any, int]] = [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, d)
            if deepest > MAX_DEPTH:
                return deepest
            stack.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def _too_deep(where: str, fix: str) -> AscswError:
    return AscswError(f"{where} is nested more than {MAX_DEPTH} levels deep, more than any document ascsw reads may "
                      f"be; {fix}")


def _no_duplicates(pairs: List[Tuple[str, Any]]) -> Dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen = set()
        for k, _ in pairs:
            if k in seen:
                raise ValueError(f"duplicate key {k!r}")
            seen.add(k)
    return out


def _text(data: Union[bytes, str], where: str, max_bytes: int, fix: str) -> str:
    if not isinstance(data, (bytes, bytearray, str)):
        raise AscswError(f"{where} is not text but a {type(data).__name__}; {fix}")
    if len(data) > max_bytes:
        raise AscswError(f"{where} is {_mib(len(data))}, larger than the {_mib(max_bytes)} such a document may be; {fix}")
    if isinstance(data, (bytes, bytearray)):
        try:
            return bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise AscswError(f"{where} is not UTF-8 text ({exc}); {fix}") from None
    return data


def load_json(data: Union[bytes, str], where: str, max_bytes: int = MAX_JSON_BYTES,
              fix: str = "fix or remove it") -> Any:
    """A JSON document's value; AscswError naming ``where`` for one too large, too deep, invalid or ambiguous."""
    text = _text(data, where, max_bytes, fix)
    if _bracket_depth(text, _JSON_STRING) > MAX_DEPTH:
        raise _too_deep(where, fix)
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except RecursionError:  # not reachable after the depth check; kept so that no input can give a traceback
        raise _too_deep(where, fix) from None
    except ValueError as exc:
        raise AscswError(f"{where} is not valid JSON ({exc}); {fix}") from None


def what_is(path: Union[Path, str]) -> str:
    """What a path is, links followed, in words for a message: "a regular file", "a folder", "a named pipe",
    "a socket", "a device", "a broken symbolic link", "unreadable (...)" or "missing"."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "a broken symbolic link" if os.path.islink(path) else "missing"
    except OSError as exc:
        return f"unreadable ({exc.strerror})"
    if stat.S_ISREG(mode):
        return "a regular file"
    if stat.S_ISDIR(mode):
        return "a folder"
    return ("a named pipe" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else
            "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")


def check_input_file(path: Union[Path, str], what: str, fix: str = "") -> Path:
    """An input that must be a regular file: "does not exist" only when nothing is there; a pipe (whose open
    would wait for a writer), a device or a folder is said for what it is."""
    p = Path(path)
    kind = what_is(p)
    if kind == "missing":
        raise AscswError(f"{what} {p} does not exist" + (f"; {fix}" if fix else ""))
    if kind != "a regular file":
        raise AscswError(f"{what} {p} is {kind}, not a regular file; give the file itself" + (f" ({fix})" if fix else ""))
    return p


def read_limited(path: Union[Path, str], max_bytes: int, what: str = "file", fix: str = "fix or remove it") -> bytes:
    """A regular file's bytes, refused (without reading it) when larger than ``max_bytes``; a FIFO or device
    (which could block forever or never end) is refused too."""
    p = Path(path)
    try:
        # O_NONBLOCK: opening a named pipe must not wait for a writer (it has no effect on regular files)
        fd = os.open(str(p), os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise AscswError(f"cannot read {p}: {exc.strerror or exc}") from None
    st = os.fstat(fd)  # before fdopen, which refuses a folder with an IsADirectoryError of its own
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise AscswError(f"{p} is not a regular file (a pipe, device or folder): a {what} must be one")
    with os.fdopen(fd, "rb") as f:  # opened once: the size checked is the size of what is read
        if st.st_size > max_bytes:
            raise AscswError(f"{p} is {_mib(st.st_size)}, larger than the {_mib(max_bytes)} a {what} may be; {fix}")
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise AscswError(f"cannot read {p}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:  # it grew while being read
        raise AscswError(f"{p} is larger than the {_mib(max_bytes)} a {what} may be; {fix}")
    return data


def read_json(path: Union[Path, str], max_bytes: int = MAX_JSON_BYTES, fix: str = "fix or remove it",
              what: str = "JSON document") -> Any:
    return load_json(read_limited(path, max_bytes, what, fix), str(path), max_bytes, fix)


def check_npz(data: bytes, where: str, max_bytes: int, fix: str = "the file is damaged") -> None:
    """Refuse an .npz whose arrays' headers claim more than ``max_bytes`` in all, before numpy allocates them
    (np.load allocates what a header claims, then fills it from a stream that can be a zip bomb)."""
    import io
    import zipfile

    import numpy as np

    total = 0
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with z.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read_header(f)
                count = 1
                for n in shape:
                    count *= int(n)
                total += count * dtype.itemsize
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise AscswError(f"{where} is not a readable .npz archive ({exc}); {fix}") from None
    if total > max_bytes:
        raise AscswError(f"{where}: its arrays claim {_mib(total)}, more than the {_mib(max_bytes)} such a file may "
                         f"hold; {fix}")


def load_toml(data: Union[bytes, str], where: str, max_bytes: int = MAX_TOML_BYTES,
              fix: str = "fix or remove it") -> Dict[str, Any]:
    text = _text(data, where, max_bytes, fix)
    if _bracket_depth(text, _TOML_SKIP) > MAX_DEPTH or _longest_dotted_key(_TOML_SKIP.sub("", text)) > MAX_DEPTH:
        raise _too_deep(where, fix)
    try:
        value = tomllib.loads(text)
    except RecursionError:
        raise _too_deep(where, fix) from None
    except tomllib.TOMLDecodeError as exc:
        raise AscswError(f"{where} is not valid TOML: {exc}") from None
    if _value_depth(value) > MAX_DEPTH:  # dotted keys and [a.b.c] headers nest without brackets
        raise _too_deep(where, fix)
    return value


def read_toml(path: Union[Path, str], max_bytes: int = MAX_TOML_BYTES, fix: str = "fix or remove it") -> Dict[str, Any]:
    return load_toml(read_limited(path, max_bytes, "TOML document", fix), str(path), max_bytes, fix)
