"""The TensorRT engine cache holds only what this runtime built: every file carries a keyed digest (HMAC under a
per-user secret, bound to the sha256 of the ONNX bytes it was built from) recorded right after the build and
checked before the next load; anything unrecorded, changed, re-keyed, linked, or in a folder others can write is
removed and rebuilt. No GPU here: these tests drive the cache logic with files, and the Segmenter's use of it
with a stand-in engine that writes a file where TensorRT would."""
import hashlib
import json
import os
import stat

import pytest

from ascsw.errors import AscswError
from ascsw.runtime.engine_cache import RECORD, EngineCache

MODEL = hashlib.sha256(b"the onnx bytes").hexdigest()
ENGINE = "TensorrtExecutionProvider_TRTKernel_graph_main_graph_123_0_0_sm87.engine"


@pytest.fixture
def cache_home(tmp_path, monkeypatch):
    monkeypatch.setenv("ASCSW_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def built(folder, name=ENGINE, data=b"engine built from the checked model"):
    """What TensorRT leaves after a build."""
    (folder / name).write_bytes(data)
    (folder / "TensorrtExecutionProvider_cache_sm87.timing").write_bytes(b"timing")


def fresh(folder, model=MODEL):
    c = EngineCache(folder, model)
    c.prepare()
    return c


def test_an_engine_this_runtime_built_is_reused(cache_home):
    folder = cache_home / "trt" / "m"
    c = fresh(folder)
    assert folder.is_dir() and stat.S_IMODE(folder.stat().st_mode) == 0o700
    built(folder)
    c.record()
    again = fresh(folder)
    assert sorted(again.kept) == sorted([ENGINE, "TensorrtExecutionProvider_cache_sm87.timing"]) and not again.removed
    assert (folder / ENGINE).read_bytes() == b"engine built from the checked model"


def test_a_planted_engine_is_removed_before_loading(cache_home):
    """The issue's case: the path is predictable from public inputs, so an engine can be put there; it was loaded
    instead of the checked model, whatever --expect-sha256 said."""
    folder = cache_home / "trt" / "m"
    fresh(folder)
    built(folder, data=b"a planted engine")
    c = fresh(folder)
    assert not (folder / ENGINE).exists() and ENGINE in dict(c.removed)


def test_a_recorded_engine_changed_afterwards_is_removed(cache_home):
    folder = cache_home / "trt" / "m"
    c = fresh(folder)
    built(folder)
    c.record()
    (folder / ENGINE).write_bytes(b"engine built from the checked modeX")  # same size, other bytes
    c = fresh(folder)
    assert not (folder / ENGINE).exists() and "digest" in dict(c.removed)[ENGINE]
    assert (folder / "TensorrtExecutionProvider_cache_sm87.timing").exists()  # the untouched file stays


def test_a_record_made_for_other_bytes_or_under_another_key_does_not_vouch(cache_home, tmp_path):
    folder = cache_home / "trt" / "m"
    c = fresh(folder)
    built(folder)
    c.record()
    other = fresh(folder, model=hashlib.sha256(b"another model").hexdigest())
    assert not (folder / ENGINE).exists() and ENGINE in dict(other.removed)
    # an attacker copying a whole cache (files and record) from another machine or user: another secret
    c = fresh(folder)
    built(folder)
    c.record()
    (cache_home / "trt" / ".key").unlink()
    c = fresh(folder)
    assert not (folder / ENGINE).exists() and ENGINE in dict(c.removed)
    # a record edited to vouch for planted bytes
    c = fresh(folder)
    built(folder)
    c.record()
    rec = json.loads((folder / RECORD).read_text())
    (folder / ENGINE).write_bytes(b"planted")
    rec["files"][ENGINE]["size"] = len(b"planted")
    rec["files"][ENGINE]["sha256"] = hashlib.sha256(b"planted").hexdigest()
    (folder / RECORD).write_text(json.dumps(rec))
    os.chmod(folder / RECORD, 0o600)
    c = fresh(folder)
    assert not (folder / ENGINE).exists()


def test_links_and_loose_permissions_are_not_trusted(cache_home, tmp_path):
    folder = cache_home / "trt" / "m"
    c = fresh(folder)
    built(folder)
    c.record()
    os.chmod(folder / ENGINE, 0o666)  # anyone could have rewritten it
    c = fresh(folder)
    assert not (folder / ENGINE).exists() and "writable" in dict(c.removed)[ENGINE]
    target = tmp_path / "elsewhere.engine"
    target.write_bytes(b"x")
    os.symlink(target, folder / ENGINE)
    c = fresh(folder)
    assert not (folder / ENGINE).is_symlink() and target.exists()  # the link is removed, never followed
    c = fresh(folder)
    built(folder)
    c.record()
    os.chmod(folder, 0o777)
    c = fresh(folder)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700 and not (folder / ENGINE).exists()


def test_a_cache_folder_owned_by_someone_else_is_refused(cache_home):
    if os.geteuid() != 0:
        pytest.skip("needs root to give a folder to another user")
    folder = cache_home / "trt" / "m"
    fresh(folder)
    os.chown(folder, 65534, 65534)
    with pytest.raises(AscswError, match="owned by uid 65534"):
        fresh(folder)


def test_the_segmenter_checks_the_cache_before_the_engine_and_records_after(tiny_bundle, cache_home, monkeypatch):
    """TensorRT is not installed here: a stand-in engine writes where TensorRT would and reports what it found."""
    from ascsw.runtime import engines, segmenter, sessions

    seen = {}

    class FakeTensorRT:
        create_s, inference_precision, input_shape = 0.0, "fp16", None

        def __init__(self, model, name, specs, threads, spin, external, precision):
            cache = next(o for p, o in specs if p == "TensorrtExecutionProvider")["trt_engine_cache_path"]
            seen.setdefault("found", []).append(sorted(os.listdir(cache)))
            if not os.path.exists(os.path.join(cache, ENGINE)):
                with open(os.path.join(cache, ENGINE), "wb") as f:
                    f.write(b"built")
            self.providers = ["TensorrtExecutionProvider"]
            self.input_shape = [1, 3, 224, 224]
            seen["cache"] = cache

    monkeypatch.setattr(sessions, "available_providers", lambda: ["TensorrtExecutionProvider", "CPUExecutionProvider"])
    monkeypatch.setattr(engines, "OnnxruntimeEngine", FakeTensorRT)
    monkeypatch.setattr(segmenter, "check_graph_matches", lambda *a: None)
    segmenter.Segmenter(tiny_bundle, backend="onnxruntime")
    assert seen["found"][0] == [] and (cache_home / "trt").is_dir()
    segmenter.Segmenter(tiny_bundle, backend="onnxruntime")
    assert ENGINE in seen["found"][1]  # recorded after the first build, so kept
    with open(os.path.join(seen["cache"], ENGINE), "wb") as f:
        f.write(b"planted")
    segmenter.Segmenter(tiny_bundle, backend="onnxruntime")
    assert ENGINE not in seen["found"][2]  # removed before the engine was made
