"""Corpus discovery (ascsw/corpus/recordings.py): globs that end, and say so when they match too much."""
import subprocess
import sys

import pytest

from ascsw.errors import AscswError


def tree_with_folder_links(root):
    """Two ROS 2 bag folders (one hidden) under a folder holding three links to itself, as `latest -> .` does."""
    for name in ("run1", ".old/run0"):
        (root / "d" / name).mkdir(parents=True)
        (root / "d" / name / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    for link in ("a", "b", "latest"):
        (root / "d" / link).symlink_to(".")
    return root


def test_a_recursive_glob_does_not_follow_folder_links(tmp_path):
    """glob.glob(recursive=True) follows the links: 3**depth paths, for ever. Run apart, so a regression fails
    on the timeout instead of hanging the suite."""
    root = tree_with_folder_links(tmp_path)
    code = ("import sys; from ascsw.corpus.recordings import expand; "
            "print([str(p) for p in expand(sys.argv[1], 'test')])")
    done = subprocess.run([sys.executable, "-c", code, f"{root}/d/**/metadata.yaml"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert eval(done.stdout) == [f"{root}/d/run1/metadata.yaml"]  # once, and not the hidden one


def test_a_list_file_line_with_a_recursive_glob_finds_the_recording(tmp_path):
    from ascsw.corpus.recordings import find_recordings

    root = tree_with_folder_links(tmp_path)
    listing = root / "corpus.txt"
    listing.write_text("d/**/run*\n")
    found, _ = find_recordings([str(listing)])
    assert found == [root / "d" / "run1"]


def test_a_glob_matching_too_much_is_one_message(tmp_path, monkeypatch):
    from ascsw.corpus import recordings

    for i in range(5):
        (tmp_path / f"r{i}").mkdir()
    monkeypatch.setattr(recordings, "MAX_GLOB_MATCHES", 3)
    with pytest.raises(AscswError, match=r"corpus entry .*/\*\*: the glob matches more than 3 paths"):
        recordings.expand(f"{tmp_path}/**", f"{tmp_path}/**")
    assert len(recordings.expand(f"{tmp_path}/r[0-2]", "e")) == 3
