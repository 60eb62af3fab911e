"""What a path is (ascsw.runtime.io.sources.input_kind): every file a reader will open in a bag folder must be a
regular file (issue 21, adversarial re-check NEW-14: a sqlite3 bag folder whose metadata.yaml was a named pipe
was taken for a bag, and rosbags then waited forever for a writer)."""
import os
import subprocess
import sys

import pytest

from ascsw.errors import AscswError
from ascsw.runtime.io.sources import input_kind


@pytest.mark.parametrize("odd", ["metadata.yaml", "x.db3", "x_0.mcap", "x.db3.zstd"])
def test_a_bag_folder_holding_a_pipe_is_refused_naming_it(tmp_path, odd):
    bag = tmp_path / "bag"
    bag.mkdir()
    for name in ("metadata.yaml", "x.db3"):
        if name != odd:
            (bag / name).write_text("x")
    os.mkfifo(bag / odd)
    with pytest.raises(AscswError, match=f"{odd} is a named pipe") as err:
        input_kind(bag)
    assert "regular file" in str(err.value)


def test_a_broken_link_in_a_bag_folder_is_refused_and_a_subfolder_is_not(tmp_path):
    bag = tmp_path / "bag"
    (bag / "notes").mkdir(parents=True)
    (bag / "metadata.yaml").write_text("x")
    (bag / "x.db3").write_text("x")
    assert input_kind(bag) == "bag"
    (bag / "x_1.db3").symlink_to(tmp_path / "gone")
    with pytest.raises(AscswError, match="x_1.db3 is a broken symbolic link"):
        input_kind(bag)


def test_ascsw_run_on_the_issue_case_ends_at_once(tmp_path):
    """The issue's case end to end: the sqlite3 bag folder's metadata.yaml a FIFO; the run hung (killed at 25 s)."""
    bag = tmp_path / "db"
    bag.mkdir()
    (bag / "db.db3").write_bytes(b"SQLite format 3\x00")
    os.mkfifo(bag / "metadata.yaml")
    code = "from ascsw.cli import run; raise SystemExit(run.main([%r, '--bundle', %r, '-o', %r]))" % (
        str(bag), str(tmp_path / "no_bundle"), str(tmp_path / "out"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "metadata.yaml is a named pipe" in proc.stderr, proc.stderr[-300:]
