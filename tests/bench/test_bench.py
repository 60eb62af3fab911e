import json
import shutil

import pytest

from ascsw.bench import device
from ascsw.bench.estimate import Estimator, reference_graphs, roofline_ms
from ascsw.cli import bench as bench_cli
from ascsw.errors import AscswError
from ascsw.profiles import list_profiles, load_profile


def test_every_shipped_profile_passes_the_schema():
    assert {"tx1", "orin-nano", "orin-nano-4gb", "host"} <= set(list_profiles())
    for name in list_profiles():
        p = load_profile(name)
        assert p.name == name and p.software.precisions and p.protocol.duration_s > 0 and p.deployment.budget_ms > 0
    orin = load_profile("orin-nano")
    assert set(orin.hardware.power_modes) == {"7W", "15W", "25W", "MAXN_SUPER"}
    assert orin.hardware.entry("peak_fp32_tflops")["status"] == "derived"
    assert orin.hardware.figure("peak_fp32_tflops") == 2.09 and orin.execution.intra_op_threads == 6
    assert all(r["status"] in ("measured", "derived", "unconfirmed") for r in orin.reference)
    assert load_profile("orin").name == "orin-nano" and "orin" in orin.aliases


def test_a_broken_profile_names_the_file_and_key(tmp_path):
    bad = tmp_path / "mine.toml"
    bad.write_text('schema = 1\nname = "mine"\ndescription = "x"\n[hardware]\n[software]\nmax_onnx_opset = 13\n'
                   '[execution]\n[protocol]\n')
    with pytest.raises(AscswError, match=r"mine.toml: needs `software.onnx_exporter`"):
        load_profile(str(bad))
    bad.write_text("not toml [")
    with pytest.raises(AscswError, match="not valid TOML"):
        load_profile(str(bad))


@pytest.mark.parametrize("name", ["orin-nano", "tx1"])
def test_estimator_calibrated_on_one_model_predicts_the_other_within_10_percent(name):
    est = Estimator(load_profile(name))
    est.calibrate()
    pytorch = [h for h in est.held_out if h["runtime"] == "pytorch"]
    assert pytorch, "the profile has a second published point to hold out"
    for h in pytorch:
        assert abs(h["error_pct"]) < 10, h


def test_the_shipped_fit_is_the_one_its_inputs_give():
    """ascsw-bench uses estimator_fit.json while the points, graphs, cost model and profile are the ones it was
    computed from; any change to them makes it stale (refit: python -m benchmarks.estimator_loo)."""
    from ascsw.bench import estimate

    orin = load_profile("orin-nano")
    record = estimate.cached_calibration(orin)
    assert record is not None, "estimator_fit.json is stale: run python -m benchmarks.estimator_loo"
    est = Estimator(orin)
    est.calibrate()
    assert all(c["fit"].startswith("estimator_fit.json") for c in est.calibration if c["key"].startswith("tensorrt"))
    import dataclasses

    from ascsw.profiles.profile import Hardware

    changed = dataclasses.replace(orin, hardware=Hardware({**orin.hardware.table, "memory_bandwidth_gbs": 1.0}))
    assert estimate.cached_calibration(changed) is None


@pytest.mark.slow
def test_the_shipped_fit_is_reproduced_by_refitting():
    from ascsw.bench import estimate

    orin = load_profile("orin-nano")
    fresh, shipped = estimate.calibration_record(orin), estimate.cached_calibration(orin)
    assert fresh["key"] == shipped["key"] and set(fresh["fit"]) == set(shipped["fit"])
    assert all(fresh["fit"][p] == pytest.approx(shipped["fit"][p]) for p in fresh["fit"])
    assert [r["error_pct"] for r in fresh["held_out"]] == pytest.approx([r["error_pct"] for r in shipped["held_out"]])


def test_tensorrt_estimates_hold_on_points_left_out_of_the_fit():
    """The targets, held out by point: the depthwise family (>= 8 points from >= 2 sources) median |error| <= 15%,
    max <= 35%; the dense family median <= 10%. The bands are per family and precision."""
    import numpy as np

    from ascsw.bench.estimate import cached_calibration

    rows = cached_calibration(load_profile("orin-nano"))["held_out"]
    dw = [r for r in rows if r["family"] == "depthwise"]
    dense = [r for r in rows if r["family"] == "dense"]
    assert len(dw) >= 8 and len({r["source_id"] for r in dw}) >= 2
    dw_err, dense_err = [abs(r["error_pct"]) for r in dw], [abs(r["error_pct"]) for r in dense]
    assert np.median(dw_err) <= 15 and max(dw_err) <= 35, sorted(dw_err)
    assert np.median(dense_err) <= 10, sorted(dense_err)
    est = Estimator(load_profile("orin-nano"))
    est.calibrate()
    assert est.bands["depthwise/fp16"]["points"] == len([r for r in dw if r["precision"] == "fp16"])
    assert est.bands["dense/int8"]["points"] == len([r for r in dense if r["precision"] == "int8"])
    # a profile without points of its own borrows the fit, and says so
    tx1 = Estimator(load_profile("tx1"))
    tx1.calibrate(load_profile("orin-nano"))
    assert tx1.transferred_from == "orin-nano" and "transferred" in tx1.band_text("tensorrt", "fp16")


def test_ascnet_quotes_the_depthwise_familys_band_and_unchecked_where_there_is_none():
    est = Estimator(load_profile("orin-nano"))
    est.calibrate()
    ascnet = reference_graphs()["ascnet"]["nodes"]
    band = est.band_for(ascnet, "fp16")
    assert band["family"] == "depthwise" and band == {**est.bands["depthwise/fp16"], "likeness": band["likeness"]}
    assert band["likeness"]["depthwise_share"] > 0.3 and band["points"] >= 8
    assert "depthwise family" in est.band_text("tensorrt", "fp16", ascnet)
    # no depthwise network was published in int8: the band says unchecked rather than borrowing the dense one
    int8 = est.band_for(ascnet, "int8")
    assert "depthwise/int8" not in est.bands and int8["points"] == 0
    assert est.band_text("tensorrt", "int8", ascnet).startswith("unchecked: no held-out depthwise-family int8 point")
    # it names its nearest bands (the family at other precisions, the precision in other families), never as its own
    assert set(int8["nearest"]) == {"depthwise/fp16", "dense/int8"} | ({"depthwise/fp32"} & set(est.bands))
    assert int8["nearest_max_abs_pct"] == max(est.bands[k]["max_abs_pct"] for k in int8["nearest"])
    yolo = reference_graphs()["yolov8n"]["nodes"]
    assert est.band_for(yolo, "int8")["family"] == "dense" and est.band_for(yolo, "int8")["points"] >= 8


def test_families_by_the_share_of_depthwise_convolutions():
    from ascsw.bench.estimate import family, likeness

    g = reference_graphs()
    for name in ("ascnet", "deeplabv3plus_mobilenetv2", "mobilenetv3_small", "mixnet_l", "efficientvit_b1_r224"):
        assert family(g[name]["nodes"]) == "depthwise", (name, likeness(g[name]["nodes"]))
    for name in ("yolov8n", "yolox_s_leaky", "resnet18", "resnet50"):
        assert family(g[name]["nodes"]) == "dense", name
    conv = {"op": "Conv", "kind": "Conv", "flops": 10, "bytes": 1}
    dw = {"op": "Conv", "kind": "DepthwiseConv", "flops": 1, "bytes": 1}
    assert family([conv] * 9 + [dw]) == "mixed"  # 10%: between the families, so no band vouches for it
    assert likeness([conv] * 3 + [dw])["depthwise_flop_share"] == pytest.approx(1 / 31)


def n(op, kind=None, nbytes=300, flops=0):
    return {"op": op, "kind": kind or op, "bytes": nbytes, "flops": flops, "macs": flops // 2}


def test_tensorrt_kernels_fuse_what_tensorrt_fuses():
    from ascsw.bench.estimate import tensorrt_kernels

    # conv + BN + activation + residual add: one kernel, which also reads the residual
    k = tensorrt_kernels([n("Conv", flops=100), n("BatchNormalization"), n("Relu"), n("Add", nbytes=300)])
    assert [x["kind"] for x in k] == ["math"] and k[0]["bytes"] == 300 + 100
    # SE: the pool, the two 1x1 convolutions on the pooled vector (SiLU inside fused), then the scale of the map
    se = [n("Conv", "DepthwiseConv", 600, 50), n("Sigmoid"), n("Mul"), n("GlobalAveragePool", nbytes=400),
          n("Conv", nbytes=8, flops=4), n("Sigmoid", nbytes=6), n("Mul", nbytes=9), n("Conv", nbytes=8, flops=4),
          n("Sigmoid", nbytes=6), n("Mul", nbytes=800), n("Conv", nbytes=500, flops=60)]
    assert [x["kind"] for x in tensorrt_kernels(se)] == ["depthwise", "memory", "math", "math", "memory", "math"]
    # a channel split is a view, a concat is eliminated, a BatchNorm + SiLU after the concat is one pointwise kernel
    mix = [n("Split"), n("Conv", "DepthwiseConv", flops=9), n("Conv", "DepthwiseConv", flops=25), n("Concat"),
           n("BatchNormalization", nbytes=700), n("Sigmoid"), n("Mul")]
    assert [(x["kind"], x["bytes"]) for x in tensorrt_kernels(mix)] == [("depthwise", 300), ("depthwise", 300),
                                                                       ("memory", 700)]
    # pools, resizes and the rest are kernels of their own; reshapes and constants are free
    assert len(tensorrt_kernels([n("Resize"), n("Reshape"), n("Constant"), n("MaxPool"), n("Transpose")])) == 3


def test_an_agx_orin_point_is_predicted_with_twice_the_sms_and_its_own_clock():
    from ascsw.bench.estimate import point_terms, published

    orin = load_profile("orin-nano")
    est = Estimator(orin)
    est.calibrate()
    ratios = {}
    for name in ("resnet50", "mobilenetv3_small"):
        g = reference_graphs()[name]
        nano = est.predict_at(g["nodes"], "fp16", 625, 68, g["io_bytes"], host=False)
        agx = est.predict_at(g["nodes"], "fp16", 1300, 204.8, g["io_bytes"], host=False, sms=16)
        ratios[name] = nano / agx
    # between the clock's ratio (1300/625: a launch-bound network) and SMs x clock (4.16: compute-bound); the
    # dense network nearer the second, the small depthwise one nearer the first (published: 4.2 and 2.2)
    assert 1300 / 625 < ratios["mobilenetv3_small"] < ratios["resnet50"] < 2 * 1300 / 625
    g = reference_graphs()["resnet50"]
    agx = est.predict_at(g["nodes"], "fp16", 1300, 204.8, g["io_bytes"], host=True, sms=16)
    data = published()
    p = next(q for q in data["points"] if q["id"] == "netspresso-agx-resnet50")
    assert float(point_terms(p, reference_graphs(), orin).ms(*est.tensorrt["fp16"])) == pytest.approx(agx)


def test_a_point_stated_by_clock_and_bandwidth_is_predicted_as_the_fit_predicts_published_ones():
    """predict_at (benchmarks/predict_point.py's path for points the fit never saw) is the fitted model itself:
    at a published point's own clock, bandwidth and timing it gives what the fit gives that point, and a lower
    clock or the copies make it slower."""
    from ascsw.bench.estimate import point_terms, published_points

    orin = load_profile("orin-nano")
    est = Estimator(orin)
    est.calibrate()
    graphs = reference_graphs()
    for p in [q for q in published_points() if q["model"] in graphs][:6]:
        g = graphs[p["model"]]
        expected = float(point_terms(p, graphs, orin).ms(*est.tensorrt[p["precision"]]))
        got = est.predict_at(g["nodes"], p["precision"], p["gpu_clock_mhz"], p["memory_bandwidth_gbs"],
                             g["io_bytes"], host=p["measure"] != "gpu_compute")
        assert got == pytest.approx(expected, rel=1e-12)
    nodes, io = graphs["yolov8s"]["nodes"], graphs["yolov8s"]["io_bytes"]
    fast = est.predict_at(nodes, "fp16", 1020, 102, io)
    assert est.predict_at(nodes, "fp16", 625, 102, io) > fast
    assert est.predict_at(nodes, "fp16", 1020, 102, io, host=True) > fast


def test_roofline_charges_the_strip_convs():
    g = reference_graphs()
    args = (2.09e12, 102.0, "fp32")
    assert roofline_ms(g["ascnet"]["nodes"], *args) > roofline_ms(g["deeplabv3plus_mobilenetv2"]["nodes"], *args)


def test_device_detection_uses_the_device_tree_model():
    orin = load_profile("orin-nano")
    assert device.matches(orin, {"model": "NVIDIA Jetson Orin Nano Developer Kit"})
    assert not device.matches(orin, {"model": "NVIDIA Jetson AGX Orin"})
    assert not device.matches(load_profile("host"), {"model": ""})


def test_bench_orin_nano_off_device_writes_labelled_table_ii(tiny_bundle, tmp_path, capsys):
    out = tmp_path / "orin.md"
    assert bench_cli.main(["--profile", "orin-nano", "--bundle", str(tiny_bundle), "--duration", "0.2",
                           "-o", str(out), "-q"]) == 0
    md = out.read_text()
    assert "Table II" in md and "| estimated |" in md and "| measured |" in md and "| paper |" in md
    report = json.loads(out.with_suffix(".json").read_text())
    # the host named with its family and int8 instruction sets, which the model name alone can hide
    assert f"host {device.host_label(report['provenance']['host'])}," in md and "isa" in report["provenance"]["host"]
    sources = {r["source"] for r in report["rows"]}
    assert sources == {"measured", "estimated", "paper"}
    for r in report["rows"]:
        for key in ("model", "backbone", "sw", "resolution", "precision", "provider", "device", "source", "fps"):
            assert key in r
        assert set(r["latency_ms"]) >= {"mean", "median", "p90", "p95", "p99"}
        assert r["fps"] == pytest.approx(1000 / r["latency_ms"]["median"])
        if r["source"] == "estimated":
            assert "estimated" in r["provider"] and r["device"] == "Jetson Orin Nano 8GB"
        if r["source"] == "measured":
            assert r["device"].startswith("host") and r["threads"] == 2
    assert report["estimator"]["held_out"] and report["provenance"]["bundle_sha256"]
    assert (tmp_path / "orin_stages.svg").read_text().startswith("<svg")
    # an existing report is not overwritten without --force
    assert bench_cli.main(["--profile", "orin-nano", "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 1
    assert "--force" in capsys.readouterr().err


def test_bench_rejects_a_mistyped_profile_and_takes_short_names(capsys):
    from ascsw.profiles import load_profile, resolve_name

    assert bench_cli.main(["--profile", "orin-nan0"]) == 1
    assert "available: host, orin-nano (orin)" in capsys.readouterr().err
    assert resolve_name("orin") == "orin-nano" and load_profile("orin").name == "orin-nano"
    assert resolve_name("tx") == "tx1"
    assert bench_cli.main(["--profile", "orin-n"]) == 1
    assert "ambiguous: it could be orin-nano, orin-nano-4gb" in capsys.readouterr().err
    assert bench_cli.main(["--list-profiles"]) == 0
    assert "orin-nano (orin)" in capsys.readouterr().out


def test_cached_default_export_is_stale_once_the_bundled_checkpoint_changes(tiny_bundle, tmp_path):
    from ascsw import checkpoint
    from ascsw.bundles import is_current as _current
    from ascsw.fsutil import sha256_file

    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)

    chosen = checkpoint.operating_points(checkpoint.bundled("ascnet")).get("host", {}).get("provenance")

    def cached_from(name, sha, point=chosen):
        m = json.loads((tiny_bundle / "manifest.json").read_text())
        m["source_checkpoint"].update(name=name, sha256=sha)
        m["metadata"]["source_checkpoint"].update(name=name, sha256=sha)  # an export records it in both
        m["metadata"]["operating_point"] = point
        (b / "manifest.json").write_text(json.dumps(m))
        return _current(b)

    current = sha256_file(checkpoint.bundled("ascnet"))
    assert cached_from("ascnet", current) is True
    assert cached_from("ascnet", "0" * 64) is False
    # a host operating point recorded (or changed) since the cached export: re-made
    assert cached_from("ascnet", current, {"command": "an older choice"}) is False
    assert cached_from("mine.safetensors", "1" * 64) is True  # a user's own export cached there is kept
    m = json.loads((tiny_bundle / "manifest.json").read_text())
    m["format_version"] = 1  # an older format is re-made
    (b / "manifest.json").write_text(json.dumps(m))
    assert _current(b) is False


# the last two had been taken, and Table I's Mean IoU column left empty
@pytest.mark.parametrize("document", ['[1, 2]', '{"rows": 5}', '{"rows": [{"model": "ascnet"}]}', '{"rows": []}',
                                      '{"architecture": "ascnet"}'])
def test_an_eval_json_of_another_shape_fails_before_the_measurement(tiny_bundle, tmp_path, capsys, monkeypatch,
                                                                    document):
    from ascsw.bench import measure

    ev = tmp_path / "eval.json"
    ev.write_text(document)
    monkeypatch.setattr(measure, "measure", lambda *a, **k: pytest.fail("measured before the check"))
    assert bench_cli.main(["--bundle", str(tiny_bundle), "--eval-json", str(ev), "--duration", "0.1",
                           "-o", str(tmp_path / "r.md"), "-q"]) == 1
    err = capsys.readouterr().err
    assert f"--eval-json {ev} is not an ascsw-eval JSON report" in err and "Traceback" not in err
    assert not list(tmp_path.glob("r.*"))


def test_table_i_carries_the_per_frame_cable_iou_for_our_rows(tmp_path):
    from ascsw.bench import report

    row = {"source": "measured", "model": "ascnet", "sw": True, "precision": "int8", "resolution": "224x224",
           "latency_ms": {"median": 12.0}, "fps": 83.3, "device": "host"}
    text = report.table1([row], {"params_paper": 7.01e6, "params_used": 5.32e6, "flops": 6.36e9},
                         {("ascnet", True): 0.3020})
    ours = [line for line in text.splitlines() if "measured (host)" in line]
    assert len(ours) == 1 and "| 0.3020 |" in ours[0]
    assert "per-frame cable IoU" in text


def test_predict_point_prints_the_band_of_networks_like_the_one_it_predicts(tiny_bundle, capsys):
    from benchmarks import predict_point

    onnx_file = str(tiny_bundle / "model.onnx")
    assert predict_point.main([onnx_file, "--precision", "fp16", "--power-mode", "15W", "--timed", "host",
                               "--published", "2.0", "--json"]) == 0
    nano = json.loads(capsys.readouterr().out)
    assert nano["family"] == "depthwise" and nano["band"]["points"] >= 8 and nano["gpu_clock_mhz"] == 625
    assert nano["inside_band"] == (abs(nano["error_pct"]) <= nano["band"]["max_abs_pct"])
    assert predict_point.main([onnx_file, "--precision", "fp16", "--device", "agx-orin-devkit", "--timed", "host",
                               "--json"]) == 0
    agx = json.loads(capsys.readouterr().out)
    assert agx["sm_count"] == 16 and agx["gpu_clock_mhz"] == 1300 and agx["predicted_ms"] < nano["predicted_ms"]
    assert predict_point.main([onnx_file, "--precision", "int8", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["band"]["points"] == 0  # no depthwise int8 point: unchecked
    assert predict_point.main([onnx_file, "--precision", "fp16", "--device", "xavier"]) == 1
    assert "--device xavier: one of agx-orin-devkit, orin-nano-8gb" in capsys.readouterr().err
