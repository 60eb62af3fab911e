"""A labelled bag says what cost frames their labels (issue 21 re-check: one colour frame stamped a second early
lost its label; the report said 8 frames and scored 7 without a word)."""
import pytest

pytest.importorskip("rosbags")

from ascsw.data.labelled_bag import LabelledBag  # noqa: E402
from ascsw.data.oblique import render_sequence  # noqa: E402
from ascsw.data.rosbag import write_realsense_bag  # noqa: E402

N = 8
TOPIC = "/labels/cable"


@pytest.fixture(scope="module")
def frames():
    seq = render_sequence(23, 0, frames=N, width=64, height=48, supersample=1)
    return list(seq), seq.info["intrinsics"]


def read(path):
    bag = LabelledBag(path, TOPIC)
    try:
        first = list(bag.frames())
        again = list(bag.frames())  # the evaluation reads a bag once per model
        return bag.notes, first, again
    finally:
        bag.close()


def test_a_frame_that_lost_its_label_to_a_stamp_glitch_is_said(tmp_path, frames, capsys):
    fs, k = frames
    write_realsense_bag(tmp_path / "bag", fs, k, mask_topic=TOPIC, colour_stamp_shift={3: -1.0})
    notes, first, again = read(tmp_path / "bag")
    assert len(first) == N and sum(f.label is not None for f in first) == N - 1
    assert any(f"1 label mask(s) on {TOPIC} paired with no colour frame" in n for n in notes), notes
    assert f"{N - 1} of {N} decoded frames carry a label and are scored" in notes
    err = capsys.readouterr().err
    assert err.count("paired with no colour frame") == 1 and str(tmp_path / "bag") in err


def test_labels_that_cannot_be_read_are_said(tmp_path, frames, monkeypatch, capsys):
    """Two label masks the label rule refuses (what a float or alpha mask gets): their frames are not scored."""
    from ascsw.errors import AscswError
    from ascsw.runtime.io import bags

    fs, k = frames
    write_realsense_bag(tmp_path / "bag", fs, k, mask_topic=TOPIC)
    real, calls = bags.decode_label, []

    def refuse_two(msg, topic):
        calls.append(1)
        if len(calls) in (2, 5):
            raise AscswError(f"{topic}: label masks in 32FC1; a label mask is cable where its value is nonzero")
        return real(msg, topic)

    monkeypatch.setattr(bags, "decode_label", refuse_two)
    bag = LabelledBag(tmp_path / "bag", TOPIC)
    try:
        got = list(bag.frames())
    finally:
        bag.close()
    assert sum(f.label is None for f in got) == 2
    assert any("2 label mask(s) could not be read" in n and "32FC1" in n for n in bag.notes), bag.notes
    assert f"{N - 2} of {N} decoded frames carry a label and are scored" in bag.notes


def test_a_clean_bag_and_sparse_labels_say_nothing(tmp_path, frames, capsys):
    fs, k = frames
    write_realsense_bag(tmp_path / "bag", fs, k, mask_topic=TOPIC, skip_mask=[2, 5])
    notes, first, _ = read(tmp_path / "bag")
    assert sum(f.label is not None for f in first) == N - 2 and notes == []  # sparse labelling is normal
    assert capsys.readouterr().err == ""


def test_the_eval_report_carries_the_label_notes(tmp_path, frames, tiny_bundle, capsys):
    import json

    from ascsw.cli import eval as eval_cli

    fs, k = frames
    write_realsense_bag(tmp_path / "bag", fs, k, mask_topic=TOPIC, colour_stamp_shift={3: -1.0})
    out = tmp_path / "report.json"
    rc = eval_cli.main(["--data", str(tmp_path / "bag"), "--label-topic", TOPIC, "--bundle", str(tiny_bundle),
                        "--sw", "off", "--obstacles", "off", "--format", "json", "-q", "-o", str(out)])
    assert rc == 0
    report = json.loads(out.read_text())
    assert any("paired with no colour frame" in n for n in report["label_notes"]), report["label_notes"]
