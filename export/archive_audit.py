"""What a TorchScript or torch.export archive may hold before torch opens it.

A bundle's hashes say only that its files are the ones its manifest lists: a manifest rewritten with the file passes
them. Loading and running an artifact (``ascsw-export --verify`` does both) must then not be where a crafted file runs
code or writes files. Each archive is read here as a zip, without torch, nothing it names imported or run, and refused
unless it holds only what an ascsw export writes: the entries torch writes for our modules, and a program made of the
tensor operators our networks use. torch then opens a copy written from exactly the records checked here.
"""
from __future__ import annotations

import ast
import collections
import io
import pickle
import pickletools
import re
import zipfile
import zlib
from typing import Any, Dict, List, Tuple

from ascsw.errors import AscswError

try:
    import lzma
except ImportError:  # a Python built without it reads no lzma entry either
    lzma = None  # type: ignore[assignment]

FIX = "re-export the bundle with ascsw-export"
# what reading a damaged zip raises: an undecodable name is a ValueError, a corrupt deflated entry a zlib.error
ZIP_ERRORS: Tuple[type, ...] = (zipfile.BadZipFile, OSError, EOFError, RuntimeError, NotImplementedError, ValueError,
                                zlib.error) + ((lzma.LZMAError,) if lzma is not None else ())
# The ATen operators that every architecture in ascsw.models exports to, as TorchScript (traced, frozen) and as
# torch.export (tests/export/test_archive_audit.py exports each one and keeps this set true). Each computes on its
# tensor inputs through checked shapes. ATen also has operators that reach outside the tensors: from_file maps a file
# named in the program (shared, writes to the tensor write the file; the tests show it overwriting one), as_strided
# and set_ address raw storage. So this is a list of what is allowed, not of what is refused: torch adds operators
# with every release.
TENSOR_OPERATORS = frozenset({
    "_convolution", "conv2d", "batch_norm", "relu", "relu_", "hardtanh_", "sigmoid", "add", "mul", "cat",
    "adaptive_avg_pool2d", "avg_pool2d", "upsample_bilinear2d", "dropout", "size"})

# What torch.export.save writes for a plain nn.Module like ours: raw tensor bytes with their configs, the graph as
# JSON, the example inputs, the extra files and the archive's version marks. torch.export.load would also unpickle
# with plain pickle (weights and constants marked use_pickle, opaque objects, a legacy whole state dict) and load
# AOTInductor's shared libraries (torch/export/pt2_archive/_package.py, torch 2.13): code that runs on loading.
PT2_ENTRIES = re.compile(r"[^/]+/(data/weights/(weight_\d+|model_weights_config\.json)"
                         r"|data/constants/(tensor_\d+|model_constants_config\.json)|models/model\.json"
                         r"|data/sample_inputs/model\.pt|extra/[^/]+|archive_format|archive_version|byteorder"
                         r"|\.data/version|\.data/serialization_id)")
PT2_CONFIGS = re.compile(r"[^/]+/data/(weights|constants)/model_(weights|constants)_config\.json")
PT2_GRAPH = re.compile(r"[^/]+/models/model\.json")
PT2_PAYLOAD = re.compile(r"(weight|tensor)_\d+")
# The graph JSON is code too: torch.export.load hands every symbolic size's expr_str to sympy.sympify (an eval;
# torch/_export/serde/serialize.py), resolves a node's target by attribute from the torch module (any function
# reachable from it, os.system through torch.serialization.os, runs on the forward pass) and execs guards_code
# (torch/export/_unlift.py). Our exports have static shapes, no guards and only TENSOR_OPERATORS.
PT2_TARGET = re.compile(r"torch\.ops\.aten\.([A-Za-z0-9_]+)\.[A-Za-z][A-Za-z0-9_]*")  # an overload: no __dunder__
SYMBOLIC_KEYS = ("as_expr", "expr_str", "as_custom_obj")
# the kinds of argument a node of ours passes (values, not operators, graphs or objects)
PT2_ARGUMENTS = frozenset({"as_none", "as_bool", "as_bools", "as_int", "as_ints", "as_float", "as_floats",
                           "as_string", "as_strings", "as_tensor", "as_tensors", "as_optional_tensors",
                           "as_scalar_type", "as_memory_format", "as_layout", "as_device"})
MAX_GRAPH_BYTES = 64 << 20  # the default model's graph is 0.35 MB

# What torch.jit.save writes for a traced, frozen module: the module's pickles, tensor bytes, the code with its debug
# source ranges, extra files and version marks.
TS_ENTRIES = re.compile(r"[^/]+/(data\.pkl|constants\.pkl|constants/\d+|data/\d+|extra/[^/]+|version|byteorder"
                        r"|\.data/version|\.data/serialization_id|code/__torch__/[A-Za-z0-9_/]+\.py(\.debug_pkl)?)")
TS_CODE = re.compile(r"[^/]+/code/(__torch__/[A-Za-z0-9_/]+)\.py")
TS_PICKLE = re.compile(r"[^/]+/(data\.pkl|constants\.pkl|code/.+\.debug_pkl)")
# The code is compiled by torch.jit.load and runs: a method named __setstate__ even while loading. A frozen trace is
# one class whose one method, forward, is a straight line of assignments, each a call of an ATen operator as
# torch.NAME on local values, CONSTANTS.cN and literals. Only that syntax is accepted.
TS_SYNTAX = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.arguments, ast.arg, ast.Assign, ast.Return, ast.Call,
             ast.keyword, ast.Attribute, ast.Name, ast.Constant, ast.List, ast.Tuple, ast.UnaryOp, ast.USub,
             ast.Load, ast.Store)
TS_CLASS_FIELDS = ("__parameters__", "__buffers__")
TS_CONSTANT = re.compile(r"c\d+")
# The pickles are read by TorchScript's own unpickler, which builds TorchScript classes and tensors; the globals they
# name are checked all the same: the tensor rebuilders, the storages, TorchScript's list builders and the classes
# that the archive's own code defines. Here they are parsed (pickletools) and rebuilt as inert records (_Record).
STORAGE_BYTES = {"FloatStorage": 4, "DoubleStorage": 8, "HalfStorage": 2, "BFloat16Storage": 2, "LongStorage": 8,
                 "IntStorage": 4, "ShortStorage": 2, "CharStorage": 1, "ByteStorage": 1, "BoolStorage": 1}
TS_GLOBALS = re.compile(r"torch\._utils _rebuild_tensor_v2|collections OrderedDict|torch\.jit\._pickle build_[a-z]+list"
                        r"|torch (" + "|".join(STORAGE_BYTES) + ")")
REBUILD_TENSOR = "torch._utils _rebuild_tensor_v2"
# TorchScript's importer maps each storage the pickles declare over its record without comparing their sizes (a
# record shorter than its storage is read, and written, out of bounds): each is compared here. Its debug source
# ranges are read without bounds checks too, when a forward fails; they serve only error messages, so the loader
# leaves them out of what torch opens.
TS_STORAGE_DIRS = {"data.pkl": "data", "constants.pkl": "constants"}
TS_DEBUG = re.compile(r"code/.+\.debug_pkl")
MAX_CODE_BYTES = 16 << 20  # the default model's code is 0.03 MB
MAX_ENTRY_BYTES = 1 << 30  # the default model's largest tensor is 3.7 MB
MAX_INFLATED_BYTES = 64 << 20  # torch compresses only TorchScript's code: the default model's is 0.06 MB


def open_archive(data: bytes, name: str, kind: str) -> Tuple[zipfile.ZipFile, List[str], str]:
    """(archive, its entries, their one root). Duplicated entries or several roots are refused: which copy torch's
    own reader would take need not be the one checked here."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        entries = archive.namelist()
    except ZIP_ERRORS as exc:  # damaged, encrypted
        raise AscswError(f"{name}: not a readable {kind} archive ({exc}); {FIX}") from None
    roots = {e.split("/")[0] for e in entries}
    if len(entries) != len(set(entries)) or len(roots) != 1:
        raise AscswError(f"{name}: refused: its entries are duplicated or under {len(roots)} roots, which an ascsw "
                         f"export never writes; {FIX}")
    inflated = sum(i.file_size for i in archive.infolist() if i.compress_type != zipfile.ZIP_STORED)
    if inflated > MAX_INFLATED_BYTES:
        raise AscswError(f"{name}: refused: its compressed entries would inflate to {inflated >> 20} MB, far more "
                         f"than an ascsw export compresses; {FIX}")
    stored = sum(i.file_size for i in archive.infolist() if i.compress_type == zipfile.ZIP_STORED)
    if stored > len(data):  # entries that overlap (each holding the next) are read whole, again and again
        raise AscswError(f"{name}: refused: its stored entries add up to {stored} bytes in a file of {len(data)}: "
                         f"they overlap, which no archive writer does; {FIX}")
    first = min(info.header_offset for info in archive.infolist())
    if first:  # zipfile reads past bytes put in front of an archive, torch's reader does not: two archives in one
        raise AscswError(f"{name}: refused: {first} bytes come before its first entry, which torch's archive reader "
                         f"and this check would read differently; {FIX}")
    return archive, entries, roots.pop()


def records_of(archive: zipfile.ZipFile, entries: List[str], root: str, name: str, kind: str) -> Dict[str, bytes]:
    """Every entry's bytes by its name under the root: what was checked, and what the loader gives torch."""
    return {e[len(root) + 1:]: read_entry(archive, e, name, kind, MAX_ENTRY_BYTES) for e in entries}


def read_entry(archive: zipfile.ZipFile, entry: str, name: str, kind: str, limit: int) -> bytes:
    """An entry's bytes, at most ``limit`` of them (its header's size is the file's word, so the read is capped)."""
    try:
        with archive.open(entry) as stream:
            data = stream.read(limit + 1)
    except ZIP_ERRORS as exc:
        raise AscswError(f"{name}: not a readable {kind} archive ({exc}); {FIX}") from None
    if len(data) > limit:
        raise AscswError(f"{name}: {entry} is over {limit >> 20} MB, far more than an ascsw export writes; {FIX}")
    return data


def check_pt2_archive(data: bytes, name: str) -> Dict[str, bytes]:
    """The records of a .pt2 whose loading and running only compute on tensors (see PT2_ENTRIES); any other is
    refused."""
    from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json

    kind = "torch.export"
    archive, entries, root = open_archive(data, name, kind)
    for entry in entries:
        if not PT2_ENTRIES.fullmatch(entry):
            raise AscswError(f"{name}: refused: it holds {entry!r}, which an ascsw export never writes and "
                             f"torch.export.load could unpickle or load as code; {FIX}")
    records = records_of(archive, entries, root, name, kind)
    for entry, raw in records.items():  # load_json bounds each document's size
        if PT2_GRAPH.fullmatch(f"{root}/{entry}"):
            _check_pt2_graph(load_json(raw, f"{name}: {entry}", MAX_GRAPH_BYTES, FIX), name)
        if PT2_CONFIGS.fullmatch(f"{root}/{entry}"):
            config = load_json(raw, f"{name}: {entry}", MAX_METADATA_BYTES, FIX)
            payloads = config.get("config") if isinstance(config, dict) else None
            if not isinstance(payloads, dict) or not all(isinstance(p, dict) for p in payloads.values()):
                raise AscswError(f"{name}: {entry} is not a torch.export payload config; {FIX}")
            pickled = sorted(k for k, p in payloads.items() if p.get("use_pickle") is not False
                             or not (isinstance(p.get("path_name"), str) and PT2_PAYLOAD.fullmatch(p["path_name"])))
            if pickled:  # a path named opaque_obj_N or custom_obj_N is unpickled whatever use_pickle says
                raise AscswError(f"{name}: refused: {entry} has {pickled[0]} stored as a pickle or an object, which "
                                 f"would run code when loaded (an ascsw export stores raw tensors); {FIX}")
    return records


def _check_pt2_graph(program: Any, name: str) -> None:
    if not isinstance(program, dict) or not isinstance(program.get("graph_module"), dict):
        raise AscswError(f"{name}: models/model.json is not an exported program; {FIX}")
    if program.get("range_constraints") or program.get("guards_code"):
        raise AscswError(f"{name}: refused: its graph has symbolic shapes or guards, which torch evaluates as code "
                         f"when loading (an ascsw export has static shapes); {FIX}")
    queue = collections.deque([program])  # in order, so that the message names a crafted graph's first wrong node
    while queue:
        item = queue.popleft()
        if isinstance(item, list):
            queue.extend(item)
        elif isinstance(item, dict):
            symbolic = next((k for k in SYMBOLIC_KEYS if k in item), None)
            if symbolic:
                raise AscswError(f"{name}: refused: its graph has symbolic values ({symbolic}), which torch evaluates "
                                 f"as code when loading (an ascsw export has static shapes and no custom objects); "
                                 f"{FIX}")
            kind = next((k for k in item if k.startswith("as_") and k not in PT2_ARGUMENTS), None)
            if kind:
                raise AscswError(f"{name}: refused: its graph passes an argument of kind {kind[:40]!r}, which a node "
                                 f"of an ascsw export never does (only tensors and plain values); {FIX}")
            if "target" in item:  # a graph node (nothing else in an exported program has a target)
                target = item["target"]
                match = PT2_TARGET.fullmatch(target) if isinstance(target, str) else None
                if not match or match.group(1) not in TENSOR_OPERATORS:
                    _refuse_operator(name, str(target))
            queue.extend(item.values())


def _refuse_operator(name: str, operator: str) -> None:
    raise AscswError(f"{name}: refused: its program calls {operator[:80]!r}, which is not one of the tensor operators "
                     f"an ascsw network is made of (torch would run it, and some operators read or write files); "
                     f"{FIX}")


def check_torchscript_archive(data: bytes, name: str) -> Dict[str, bytes]:
    """The records of a TorchScript archive that holds what the traced, frozen module of an ascsw export holds (see
    TS_SYNTAX, TS_GLOBALS and TS_STORAGE_DIRS); any other is refused."""
    kind = "TorchScript"
    archive, entries, root = open_archive(data, name, kind)
    for entry in entries:
        if not TS_ENTRIES.fullmatch(entry):
            raise AscswError(f"{name}: refused: it holds {entry!r}, which an ascsw export never writes; {FIX}")
    records = records_of(archive, entries, root, name, kind)
    classes = set()
    for entry, source in records.items():
        code = TS_CODE.fullmatch(f"{root}/{entry}")
        if code:
            if len(source) > MAX_CODE_BYTES:
                raise AscswError(f"{name}: {entry} is over {MAX_CODE_BYTES >> 20} MB of code, far more than an ascsw "
                                 f"export writes; {FIX}")
            try:
                tree = ast.parse(source.decode("utf-8"), entry)
            except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:  # ValueError: undecodable, NUL
                raise AscswError(f"{name}: {entry} is not TorchScript code ({type(exc).__name__}: "
                                 f"{str(exc)[:80]}); {FIX}") from None
            classes.add(code.group(1).replace("/", ".") + " " + _check_torchscript_code(tree, name, entry))
    for entry, pickled in records.items():
        if TS_PICKLE.fullmatch(f"{root}/{entry}"):
            _check_pickle_globals(pickled, classes, name, entry)
        if entry in TS_STORAGE_DIRS:
            _check_storages(pickled, classes, records, TS_STORAGE_DIRS[entry], name, entry)
    return records


def _check_pickle_globals(data: bytes, classes: set, name: str, entry: str) -> None:
    try:
        ops = [(op.name, arg) for op, arg, _ in pickletools.genops(data)]
    except Exception as exc:  # noqa: BLE001 - genops only parses; whatever a damaged pickle raises, nothing runs
        raise AscswError(f"{name}: {entry} is not a readable pickle ({type(exc).__name__}: {str(exc)[:80]}); "
                         f"{FIX}") from None
    for op, arg in ops:
        if op in ("STACK_GLOBAL", "INST", "OBJ") or (op == "GLOBAL" and not (arg in classes
                                                                              or TS_GLOBALS.fullmatch(arg))):
            what = f"the global {arg!r}" if op == "GLOBAL" else f"a {op} opcode"
            raise AscswError(f"{name}: refused: {entry} names {what}, which an ascsw export never pickles and "
                             f"torch.jit.load would build; {FIX}")


class _Record:
    """What a checked pickle's global becomes here: its arguments, kept; nothing it names is imported or run."""
    made: List[Any]  # each subclass's own list (see _StructureReader.find_class)
    qualname = ""

    def __new__(cls, *args: Any) -> "_Record":
        record = super().__new__(cls)
        # the arguments as they are now (torch's unpickler uses them at once, before later opcodes could append to
        # a list among them), one level deep: a pickle can share a list with itself, and a deeper copy doubled with
        # each level of sharing
        record.args = tuple(tuple(a) if isinstance(a, list) else a for a in args)
        record.items = []
        cls.made.append(record)
        return record

    def __init__(self, *args: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        pass

    def __setitem__(self, key: Any, value: Any) -> None:
        self.items.append(key)

    def append(self, value: Any) -> None:
        self.items.append(value)

    def extend(self, values: Any) -> None:
        self.items.extend(values)


class _Storage:
    """A storage as its persistent id declared it (kind, record key, elements); a pickle's BUILD on it fails."""
    __slots__ = ("declared",)

    def __init__(self, declared: Tuple[str, str, int]):
        object.__setattr__(self, "declared", declared)

    def __setattr__(self, key: str, value: Any) -> None:
        raise pickle.UnpicklingError("a storage's state cannot be changed")

    def __setstate__(self, state: Any) -> None:
        raise pickle.UnpicklingError("a storage's state cannot be changed")


class _StructureReader(pickle.Unpickler):
    def __init__(self, data: bytes, classes: set):
        super().__init__(io.BytesIO(data))
        self.classes, self.storages, self.made = classes, [], []

    def find_class(self, module: str, name: str) -> Any:
        qualname = f"{module} {name}"
        if qualname not in self.classes and not TS_GLOBALS.fullmatch(qualname):
            raise pickle.UnpicklingError(f"the global {qualname!r}")
        return type(name, (_Record,), {"qualname": qualname, "made": self.made})

    def persistent_load(self, pid: Any) -> Any:
        """('storage', torch KIND, key, location, elements): KIND must be a storage type (torch reads any global
        there as an element type, so the archive's own class or OrderedDict would have sized the record as 0)."""
        kind = pid[1].qualname if isinstance(pid, tuple) and len(pid) == 5 and isinstance(pid[1], type) \
            and issubclass(pid[1], _Record) else ""
        if not (kind.startswith("torch ") and kind[len("torch "):] in STORAGE_BYTES and pid[0] == "storage"
                and isinstance(pid[2], str) and isinstance(pid[4], int) and not isinstance(pid[4], bool)):
            raise pickle.UnpicklingError(f"a persistent id {_shown(pid)} that is not a storage")
        storage = _Storage((kind[len("torch "):], pid[2], pid[4]))
        self.storages.append(storage)
        return storage


def _shown(value: Any, depth: int = 0) -> str:
    """A short text of a value from a hostile pickle: two levels, eight items, 40 characters each (the repr of a
    tuple shared with itself doubles per level, and that of an int of 5000 digits raises)."""
    if isinstance(value, tuple):
        if depth >= 2 or len(value) > 8:
            return f"a tuple of {len(value)}"
        return "(" + ", ".join(_shown(v, depth + 1) for v in value) + ")"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return "an integer of more than 64 bits"
    if isinstance(value, (int, float, str, bytes, type(None))):
        return repr(value[:40] if isinstance(value, (str, bytes)) else value)
    return type(value).__name__


def _check_storages(data: bytes, classes: set, records: Dict[str, bytes], folder: str, name: str,
                    entry: str) -> None:
    """Each storage the pickle declares is exactly its record's size, and each tensor lies inside its storage."""
    reader = _StructureReader(data, classes)
    try:
        reader.load()
    except Exception as exc:  # noqa: BLE001 - nothing a hostile pickle names is run here (see _Record)
        raise AscswError(f"{name}: {entry} is not a pickle an ascsw export writes ({type(exc).__name__}: "
                         f"{str(exc)[:80]}); {FIX}") from None
    for storage in reader.storages:
        kind, key, numel = storage.declared
        record = records.get(f"{folder}/{key}")
        if record is None or numel < 0 or len(record) != numel * STORAGE_BYTES[kind]:
            got = "no record" if record is None else f"{len(record)} bytes"
            raise AscswError(f"{name}: refused: {entry} declares a {kind} of {_shown(numel)} elements in {folder}/"
                             f"{key[:40]}, which holds {got}: torch would read and write past it; {FIX}")
    for call in reader.made:
        if call.qualname == REBUILD_TENSOR and not _inside_storage(call.args):
            raise AscswError(f"{name}: refused: {entry} places a tensor outside its storage "
                             f"({_shown(call.args[1:4])}); {FIX}")


def _inside_storage(args: tuple) -> bool:
    if len(args) < 4 or not isinstance(args[0], _Storage):
        return False
    numel = args[0].declared[2]
    offset, size, stride = args[1:4]
    if not (isinstance(size, tuple) and isinstance(stride, tuple) and len(size) == len(stride)):
        return False
    if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in (offset, *size, *stride)):
        return False
    if 0 in size:
        return offset <= numel
    return offset + sum((n - 1) * step for n, step in zip(size, stride)) < numel


def _check_torchscript_code(tree: ast.Module, name: str, entry: str) -> str:
    """The name of the one class the code defines, once its every line is of the shape a frozen trace writes."""
    def refuse(what: str) -> None:
        raise AscswError(f"{name}: refused: {entry} has {what}, which the frozen trace of an ascsw export never has "
                         f"(torch would compile and run it); {FIX}")

    for node in ast.walk(tree):  # calls first, so that the message names the operator a crafted file calls
        if isinstance(node, ast.Call):
            called = _dotted(node.func)
            if called.startswith("torch.") and called.count(".") == 1:
                if called[len("torch."):] not in TENSOR_OPERATORS:
                    _refuse_operator(name, called)
            else:
                refuse(f"a call of {called}")
    for node in ast.walk(tree):
        if not isinstance(node, TS_SYNTAX):
            refuse(f"{type(node).__name__} syntax")
    if len(tree.body) != 1 or not isinstance(tree.body[0], ast.ClassDef) or tree.body[0].decorator_list:
        refuse("something other than one class")
    cls = tree.body[0]
    for item in cls.body:
        if isinstance(item, ast.FunctionDef):
            if item.name != "forward" or item.decorator_list:
                refuse(f"a method {item.name!r}")
            _check_forward(item, refuse)
        elif not (isinstance(item, ast.Assign) and len(item.targets) == 1 and isinstance(item.targets[0], ast.Name)
                  and item.targets[0].id in TS_CLASS_FIELDS and isinstance(item.value, ast.List)
                  and all(isinstance(v, ast.Constant) and isinstance(v.value, str) for v in item.value.elts)):
            refuse("a class body other than its parameter and buffer lists")
    return cls.name


def _check_forward(forward: ast.FunctionDef, refuse) -> None:
    """A straight line over its arguments, the values it assigns, torch.OPERATOR, CONSTANTS.cN and literals."""
    args = forward.args
    if args.vararg or args.kwarg or args.kwonlyargs or args.defaults or getattr(args, "posonlyargs", None):
        refuse("a forward with default, keyword-only or variadic arguments")
    local = {a.arg for a in args.args}
    for statement in forward.body:
        if not isinstance(statement, (ast.Assign, ast.Return)):
            refuse(f"a {type(statement).__name__} statement in forward")
        for node in ast.walk(statement):
            if isinstance(node, ast.Attribute):
                attribute = _dotted(node)
                root, _, rest = attribute.partition(".")
                if not ((root == "torch" and rest in TENSOR_OPERATORS)
                        or (root == "CONSTANTS" and TS_CONSTANT.fullmatch(rest))):
                    refuse(f"the attribute {attribute}")
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load):
                if node.id not in local and node.id not in ("torch", "CONSTANTS"):
                    refuse(f"a name {node.id!r} it does not define")
        if isinstance(statement, ast.Assign):
            local.update(n.id for t in statement.targets for n in ast.walk(t) if isinstance(n, ast.Name))


def _dotted(node: ast.AST) -> str:
    """``a.b.c`` for a chain of attributes on a name; anything else as ``<expression>`` (ast.unparse is 3.9+)."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    parts.append(node.id if isinstance(node, ast.Name) else "<expression>")
    return ".".join(reversed(parts))
