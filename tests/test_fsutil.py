"""Atomic outputs under stress: a live writer in another PID namespace keeps its staging folder; two writers of one
output without --force never both succeed; a full disk is one message and nothing half-written."""
import errno
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ascsw import fsutil
from ascsw.errors import AscswError
from tests.conftest import mounted_tmpfs

HOLD_STAGING = """
import sys, time
from pathlib import Path
from ascsw.fsutil import staging_dir
stage = staging_dir(Path(sys.argv[1]))
(stage / "work").write_text("in progress")
print(stage, flush=True)
time.sleep(float(sys.argv[2]))
"""


def _start_holder(dest, seconds=60, prefix=()):
    proc = subprocess.Popen(list(prefix) + [sys.executable, "-c", HOLD_STAGING, str(dest), str(seconds)],
                            stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline().strip()
    assert line, "the holder never staged"
    return proc, Path(line)


def test_a_live_writer_whose_pid_this_process_cannot_see_keeps_its_staging(tmp_path, monkeypatch):
    """What another PID namespace looks like from here: os.kill(pid, 0) says no such process."""
    dest = tmp_path / "out"
    proc, stage = _start_holder(dest)
    try:
        def no_such_process(pid, sig):
            raise ProcessLookupError(pid)

        monkeypatch.setattr(os, "kill", no_such_process)
        assert fsutil.remove_stale_staging(dest) == []
        assert (stage / "work").is_file()
    finally:
        proc.kill()
        proc.wait()
    monkeypatch.undo()
    assert stage in fsutil.remove_stale_staging(dest)  # once its writer is gone, it is stale
    assert not stage.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def _free_pid_here(start=30000):
    pid_max = int(Path("/proc/sys/kernel/pid_max").read_text())
    for pid in range(min(start, pid_max - 1), 300, -1):
        if not Path(f"/proc/{pid}").exists():
            return pid
    pytest.skip("no free pid")


def test_a_live_writer_in_another_pid_namespace_keeps_its_staging(tmp_path):
    """The issue's case for real: the writer runs in a new PID namespace, with a pid that does not exist here."""
    if shutil.which("unshare") is None or os.geteuid() != 0:
        pytest.skip("needs unshare and root to make a PID namespace")
    pid = _free_pid_here()
    script = (f"echo {pid - 1} > /proc/sys/kernel/ns_last_pid && "
              f"{sys.executable} -c '{HOLD_STAGING}' {tmp_path / 'out'} 60; true")
    probe = subprocess.run(["unshare", "--pid", "--fork", "--mount-proc", "sh", "-c", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot make a PID namespace here: {probe.stderr.decode().strip()}")
    proc = subprocess.Popen(["unshare", "--pid", "--fork", "--mount-proc", "sh", "-c", script],
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stage = Path(proc.stdout.readline().strip())
        assert stage.is_dir() and f".{pid}." in stage.name  # its name carries a pid that means nothing here
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
        assert fsutil.remove_stale_staging(tmp_path / "out") == []
        with fsutil.atomic_dir(tmp_path / "out") as tmp:  # a second run writing the same output
            (tmp / "x").write_text("second")
        assert (stage / "work").is_file(), "the second run deleted the live writer's staging folder"
    finally:
        os.killpg(proc.pid, 9)
        proc.wait()


def test_a_staging_folder_without_a_lock_is_kept_while_young(tmp_path):
    """An entry whose lock is not there (a writer between mkdtemp and taking its lock, or an older ascsw) is only
    removed once it is old."""
    young = tmp_path / f".out.{_free_pid_here()}.abcd.tmp"
    young.mkdir()
    assert fsutil.remove_stale_staging(tmp_path / "out") == [] and young.is_dir()
    old = time.time() - fsutil.UNLOCKED_STALE_AFTER_S - 10
    os.utime(young, (old, old))
    assert fsutil.remove_stale_staging(tmp_path / "out") == [young] and not young.exists()


@pytest.mark.parametrize("kind", ["dir", "file"])
def test_two_writers_of_one_output_without_force_never_both_succeed(tmp_path, kind):
    dest = tmp_path / "out"
    atomic = fsutil.atomic_dir if kind == "dir" else fsutil.atomic_file

    def write(tmp, text):
        (tmp / "data").write_text(text) if kind == "dir" else tmp.write_text(text)

    def read():
        return (dest / "data").read_text() if kind == "dir" else dest.read_text()

    with pytest.raises(AscswError, match="appeared while this run was writing"):
        with atomic(dest) as first:
            write(first, "first")
            with atomic(dest) as second:  # started after the first, finishes before it
                write(second, "second")
            assert read() == "second"
    assert read() == "second"  # the first refused at the end; the output is the second's, whole
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # nothing staged is left
    with atomic(dest, force=True) as third:  # with --force the later writer replaces it
        write(third, "third")
    assert read() == "third"


def test_replacing_a_file_with_a_folder_and_back_without_force_is_refused(tmp_path):
    dest = tmp_path / "out"
    with pytest.raises(AscswError):
        with fsutil.atomic_dir(dest) as tmp:
            (tmp / "x").write_text("1")
            dest.write_text("someone else's file")
    assert dest.read_text() == "someone else's file"


# ---- full disk -----------------------------------------------------------------------------------------------

def test_a_checked_image_write_raises_on_a_full_device():
    """/dev/full returns ENOSPC to every write: the real error, without filling a disk."""
    from ascsw.runtime.io.images import write_png

    with pytest.raises(OSError) as err:
        write_png(Path("/dev/full"), np.zeros((64, 64, 3), np.uint8))
    assert err.value.errno == errno.ENOSPC


def test_enospc_anywhere_in_a_command_is_one_message_and_exit_1(capsys):
    from ascsw.cli._common import run_cli

    def body(argv):
        raise OSError(errno.ENOSPC, "No space left on device", "/data/out/report.md")

    assert run_cli("ascsw-x", body, []) == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [err.strip()] and "No space left on device" in err and "/data/out/report.md" in err


@pytest.mark.parametrize("writer", ["staging", "atomic_dir", "atomic_file"])
def test_a_full_disk_message_names_the_output(tmp_path, writer, capsys):
    """write() on a full disk raises ENOSPC with no file name (the re-check: "a write failed: No space left on
    device"): the output being written is named."""
    from ascsw.cli._common import run_cli

    dest = tmp_path / "out"

    def body(argv):
        with getattr(fsutil, writer)(dest):
            raise OSError(errno.ENOSPC, "No space left on device")

    assert run_cli("ascsw-x", body, []) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"ascsw-x: error: cannot write {dest}: No space left on device") and "\n" not in err, err


@pytest.mark.parametrize("writer", ["staging", "atomic_dir"])
def test_an_output_folder_removed_mid_run_is_one_message(tmp_path, writer, capsys):
    """`rm -rf` of the output's parent while the run writes (the re-check: two chained FileNotFoundError
    tracebacks): one line saying the staging folder disappeared, exit 1."""
    from ascsw.cli._common import run_cli

    dest = tmp_path / "del" / "out"

    def body(argv):
        with getattr(fsutil, writer)(dest) as tmp:
            (tmp / "masks").mkdir()
            shutil.rmtree(tmp_path / "del")
            (tmp / "masks" / "000001.png").write_bytes(b"png")

    assert run_cli("ascsw-x", body, []) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "staging folder" in err and "disappeared" in err and str(tmp_path / "del") in err, err


def test_a_missing_file_outside_any_staging_folder_is_still_a_bug(tmp_path):
    from ascsw.cli._common import run_cli

    def body(argv):
        (tmp_path / "no" / "such").read_bytes()

    with pytest.raises(FileNotFoundError):
        run_cli("ascsw-x", body, [])


def test_a_read_only_filesystem_is_said_as_such(tmp_path, monkeypatch):
    """EROFS was reported as "permission denied": an unwritable folder on a read-only mount says so."""
    import types

    real = os.statvfs
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    monkeypatch.setattr(os, "statvfs", lambda path: types.SimpleNamespace(f_flag=real(path).f_flag | os.ST_RDONLY))
    with pytest.raises(AscswError, match="read-only file system"):
        fsutil.check_writable(tmp_path / "out")
    monkeypatch.setattr(os, "statvfs", lambda path: types.SimpleNamespace(f_flag=real(path).f_flag & ~os.ST_RDONLY))
    with pytest.raises(AscswError, match="permission denied"):
        fsutil.check_writable(tmp_path / "out")


def test_a_read_only_filesystem_is_found_by_its_mount_flag(tmp_path):
    """The real check on a real read-only tmpfs, where this process may mount one."""
    with mounted_tmpfs(tmp_path / "ro", "ro,size=64k") as mnt:
        with pytest.raises(AscswError, match="read-only file system") as err:
            fsutil.check_writable(mnt / "out")
        assert str(mnt) in str(err.value)


def test_atomic_file_syncs_before_it_renames(tmp_path, monkeypatch):
    """Errors a filesystem reports late (NFS, quotas) surface before the output is renamed into place."""
    def failing_fsync(fd):
        raise OSError(errno.EDQUOT, "Disk quota exceeded")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError):
        with fsutil.atomic_file(tmp_path / "r.md") as tmp:
            tmp.write_text("report")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def full_disk(tmp_path):
    """A 64 kB tmpfs (real ENOSPC) where this process may mount one (root with CAP_SYS_ADMIN); else skipped."""
    with mounted_tmpfs(tmp_path / "disk", "size=64k") as mnt:
        yield mnt


def test_checkpoints_and_training_state_on_a_full_disk_are_oserrors(full_disk):
    """safetensors' and torch's own writers raise their own error types on ENOSPC (a traceback from ascsw-train);
    written through Python, a full disk is an OSError, which every command reports in one line."""
    torch = pytest.importorskip("torch")
    from ascsw import checkpoint
    from ascsw.models import create_model
    from ascsw.training.loop import save_state

    model = create_model("ascnet", width_mult=0.25, head_channels=32)
    with pytest.raises(OSError) as err:
        checkpoint.save(model, full_disk / "c.safetensors")
    assert err.value.errno == errno.ENOSPC
    with pytest.raises(OSError) as err:
        save_state(full_disk / "state.pt", {"w": torch.zeros(100_000)})
    assert err.value.errno == errno.ENOSPC
    assert list(full_disk.iterdir()) == []  # nothing half-written left


def test_an_output_under_a_linked_folder_is_checked_where_the_link_points(tmp_path):
    data = tmp_path / "data"
    (data / "rgb").mkdir(parents=True)
    os.symlink(data, tmp_path / "link")
    with pytest.raises(AscswError, match="lies inside the input"):
        fsutil.check_writable(tmp_path / "link" / "rgb", force=True, inputs=[data])
    with pytest.raises(AscswError, match="lies inside the input"):  # and an input given through a link
        fsutil.check_writable(data / "out", force=True, inputs=[tmp_path / "link"])
    os.symlink(data / "rgb", tmp_path / "out_link")  # replacing a link replaces the link, not what it points to
    fsutil.check_writable(tmp_path / "out_link", force=True, inputs=[data])


@pytest.mark.parametrize("command, argv", [
    ("eval", ["--bundle", "{bundle}", "--data", "{data}", "-o", "{data}", "--force", "-q"]),
    ("eval", ["--bundle", "{bundle}", "--data", "{data}", "-o", "{bundle}/manifest.json", "--force", "-q"]),
    ("bench", ["--bundle", "{bundle}", "-o", "{bundle}/manifest", "--force", "-q"]),
    ("train", ["{data}", "-o", "{data}", "--force", "--steps", "1"]),
])
def test_no_command_writes_its_report_over_its_inputs(tmp_path, tiny_bundle, command, argv, capsys):
    import importlib

    bundle = tmp_path / "b"
    shutil.copytree(tiny_bundle, bundle)
    data = tmp_path / "d"
    (data / "images").mkdir(parents=True)
    before = (bundle / "manifest.json").read_bytes()
    args = [a.format(bundle=bundle, data=data) for a in argv]
    assert importlib.import_module(f"ascsw.cli.{command}").main(args) == 1
    err = capsys.readouterr().err
    assert "would destroy it" in err and "Traceback" not in err
    assert (bundle / "manifest.json").read_bytes() == before and (data / "images").is_dir()


def test_a_dangling_link_as_the_output_is_refused_before_any_work_without_force(tmp_path):
    """An adversarial pass: exists() follows the link, so `-o LINK` to a missing target passed the check and the
    whole run was then thrown away as "appeared while this run was writing it"."""
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "nowhere")
    with pytest.raises(AscswError, match="already exists \\(a link to the missing .*nowhere\\); pass --force"):
        fsutil.check_writable(link)
    fsutil.check_writable(link, force=True)  # with --force the link itself is replaced, as replace_with does
    staged = tmp_path / "staged"
    staged.write_text("new")
    fsutil.replace_with(staged, link, force=True)
    assert not link.is_symlink() and link.read_text() == "new" and not (tmp_path / "nowhere").exists()


@pytest.mark.parametrize("name", [".", "..", "x" * 250])
def test_an_output_named_by_relation_or_too_long_to_stage_is_refused_first(tmp_path, monkeypatch, name):
    """An adversarial pass: `-o .` / `-o ..` with --force was a FileExistsError or ValueError traceback (ascsw-data
    only after generating everything), and a 250-byte name an ENAMETOOLONG from the staging folder."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(AscswError, match="names a folder by its relation|choose a shorter name"):
        fsutil.check_writable(name, force=True)
    long = "x" * (255 - fsutil.STAGING_NAME_EXTRA)
    fsutil.check_writable(long, force=True)  # the longest stageable name: staged, locked and put in place
    with fsutil.atomic_file(long, force=True) as tmp:
        tmp.write_text("ok")
    assert (tmp_path / long).read_text() == "ok"


def test_a_figure_is_saved_in_its_suffixs_format_and_replaced_only_with_force(tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    svg, png = tmp_path / "a.svg", tmp_path / "a.png"
    assert fsutil.save_figure(fig, svg, dpi=50) == str(svg) and b"<svg" in svg.read_bytes()[:400]
    fsutil.save_figure(fig, png, dpi=50)
    assert png.read_bytes().startswith(b"\x89PNG")
    # a picture that appeared since the run's check (a run beside this one) is kept without force
    with pytest.raises(AscswError, match="already exists"):
        fsutil.save_figure(fig, png, dpi=50)
    fsutil.save_figure(fig, png, dpi=60, force=True)
    plt.close(fig)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "a.svg"]  # no temporary file left


def test_an_output_under_a_file_names_that_file(tmp_path):
    """mkdir's own reason is only "File exists", which does not say which path is in the way."""
    (tmp_path / "notes").write_text("mine")
    with pytest.raises(AscswError, match=f"{tmp_path / 'notes'} is a file, not a folder"):
        fsutil.check_writable(tmp_path / "notes" / "run" / "out.md")
    assert (tmp_path / "notes").read_text() == "mine"
