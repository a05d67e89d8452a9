"""Result folders: claimed atomically, never replacing what the package did not write, nothing left by signals."""

import os
import signal
import stat
import subprocess
import sys

import pytest

from nsomo_cosim.results import MARKER, result_folder


def _write(out, overwrite=False, text="x"):
    with result_folder(out, overwrite=overwrite) as tmp:
        (tmp / "a.txt").write_text(text)


def test_complete_folder_has_marker_and_plain_permissions(tmp_path):
    _write(tmp_path / "r")
    assert (tmp_path / "r" / "a.txt").read_text() == "x" and (tmp_path / "r" / MARKER).is_file()
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "r").stat().st_mode) == 0o777 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]  # no lock, no partial left


def test_second_run_into_the_same_out_is_refused_while_the_first_runs(tmp_path):
    out = tmp_path / "r"
    with result_folder(out) as tmp:
        (tmp / "a.txt").write_text("first")
        with pytest.raises(FileExistsError, match="another run"):
            _write(out, text="second")
    assert (out / "a.txt").read_text() == "first"
    with pytest.raises(FileExistsError, match="--overwrite"):
        _write(out, text="third")
    _write(out, overwrite=True, text="fourth")
    assert (out / "a.txt").read_text() == "fourth"


def test_overwrite_refuses_what_the_package_did_not_write(tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "data.csv").write_text("precious")
    with pytest.raises(FileExistsError, match="not written by nsomo-cosim"):
        _write(user, overwrite=True)
    assert (user / "data.csv").read_text() == "precious"
    f = tmp_path / "file"
    f.write_text("keep")
    with pytest.raises(FileExistsError, match="not a result folder"):
        _write(f, overwrite=True)
    assert f.read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == ["file", "mine"]


def test_current_folder_refused_before_any_work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for out in (".", "..", str(tmp_path)):
        with pytest.raises(ValueError, match="current folder"):
            _write(out, overwrite=True)


def test_failure_inside_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with result_folder(tmp_path / "r"):
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


SLOW = """
import signal, sys, time
from nsomo_cosim.results import result_folder
signal.signal(signal.SIGINT, signal.default_int_handler)  # a background job starts with SIGINT ignored
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})  # and may inherit them blocked
with result_folder(sys.argv[1]) as tmp:
    (tmp / "a").write_text("x")
    print("started", flush=True)
    time.sleep(60)
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_signals_leave_nothing_that_looks_like_a_result(tmp_path, sig):
    out = tmp_path / "r"
    p = subprocess.Popen([sys.executable, "-c", SLOW, str(out)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "started"
    p.send_signal(sig)
    p.wait(timeout=20)
    assert not out.exists()
    left = sorted(x.name for x in tmp_path.iterdir())
    if sig == signal.SIGKILL:  # nothing can run on SIGKILL: the next run cleans up after the dead process
        assert left and all(n.startswith(".r.") for n in left)
        _write(out)
        assert sorted(x.name for x in tmp_path.iterdir()) == ["r"]
    else:
        assert left == []


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _write_files(out, **files):
    with result_folder(out, overwrite=True) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)


def test_a_symlink_out_is_refused_and_its_target_never_made(tmp_path):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere" / "deep")  # dangling
    with pytest.raises(FileExistsError, match="is a symbolic link"):
        with result_folder(link):
            pass
    assert not (tmp_path / "nowhere").exists()


def test_an_empty_lock_is_stale_after_the_grace_time(tmp_path, capsys):
    from nsomo_cosim.results import LOCK_GRACE_S

    out = tmp_path / "r"
    lock = tmp_path / ".r.lock"
    lock.write_text("")  # a kill between creating the lock and writing the pid
    with pytest.raises(FileExistsError, match="pid not yet written"):  # young: a run may be starting
        _write_files(out, a="1")
    old = lock.stat().st_mtime - LOCK_GRACE_S - 5
    os.utime(lock, (old, old))
    _write_files(out, a="1")
    assert (out / "a").read_text() == "1" and not lock.exists()
    assert ".r.lock" in capsys.readouterr().err


def test_leftovers_of_dead_runs_are_cleaned_whatever_the_name(tmp_path):
    """A name with glob characters is matched literally; superseded .old- folders are cleaned too."""
    out = tmp_path / "r[1]"
    pid = _dead_pid()
    for kind in ("partial", "old"):
        (tmp_path / f".r[1].{kind}-{pid}-x").mkdir()
    (tmp_path / f".r1.partial-{pid}-x").mkdir()  # another name that the glob 'r[1]' would match: kept
    _write_files(out, a="1")
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".r1.partial-{pid}-x", "r[1]"]


def test_overwrite_refuses_a_folder_holding_files_the_package_did_not_write_files(tmp_path):
    out = tmp_path / "r"
    _write_files(out, a="1")
    _write_files(out, a="2")  # only its own files: replaced
    assert (out / "a").read_text() == "2"
    (out / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match=r"holds 1 file\(s\) nsomo-cosim did not write \(notes.txt\)"):
        _write_files(out, a="3")
    assert (out / "notes.txt").read_text() == "mine" and (out / "a").read_text() == "2"
