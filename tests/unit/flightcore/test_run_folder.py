"""Run folders: out-dir checks, the flock lock, overwrite rules, atomic writes (also on a full disk).

The read-only and full-disk cases use real tmpfs mounts (root in CI); where mounting is not
possible (not root, no CAP_SYS_ADMIN) they are skipped with that reason.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from flightcore.errors import ConfigError
from flightcore.run_folder import (LOCK_NAME, RunFolderError, RunFolderLock, WriteError, check_out_dir,
                                   prepare_run_folder, write_atomic)


@contextlib.contextmanager
def tmpfs(where: Path, size: str, read_only: bool = False):
    where.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (",ro" if read_only else "")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(where)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or 'mount failed'}): needs root")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


# ------------------------------------------------------------------------------------------
# check_out_dir


def test_an_existing_file_is_not_a_run_folder(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(RunFolderError, match=r"exists and is not a folder"):
        check_out_dir(f)
    with pytest.raises(RunFolderError, match=r"lies under '.*/f', which is a file"):
        check_out_dir(f / "a" / "b")
    assert f.read_text() == "x"


def test_a_missing_folder_under_a_writable_one_is_fine_and_not_created(tmp_path):
    assert check_out_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert list(tmp_path.iterdir()) == []        # the write probe left nothing


def test_a_read_only_mount_is_refused_even_for_root(tmp_path):
    with tmpfs(tmp_path / "ro", "1m", read_only=True) as ro:
        with pytest.raises(RunFolderError, match=r"read-only file system"):
            check_out_dir(ro / "run")
        with pytest.raises(RunFolderError, match=r"read-only file system"):
            check_out_dir(ro)


def test_a_folder_without_write_permission_is_refused_by_the_probe(tmp_path):
    d = tmp_path / "locked"
    d.mkdir()
    d.chmod(0o500)
    try:
        if os.access(d, os.W_OK) and os.geteuid() == 0:
            # root ignores permission bits: the probe writes, so the folder is usable for root
            assert check_out_dir(d / "run") == d / "run"
        else:
            with pytest.raises(RunFolderError, match=r"cannot write in"):
                check_out_dir(d / "run")
    finally:
        d.chmod(0o700)


# ------------------------------------------------------------------------------------------
# the lock


def test_a_second_lock_on_a_folder_names_the_holder(tmp_path):
    with RunFolderLock(tmp_path / "run") as held:
        assert (tmp_path / "run" / LOCK_NAME).read_text() == f"{os.getpid()}\n"
        with pytest.raises(RunFolderError, match=rf"is in use by PID {os.getpid()}"):
            RunFolderLock(tmp_path / "run").acquire()
        assert held.path.exists()
    assert not (tmp_path / "run" / LOCK_NAME).exists()
    with RunFolderLock(tmp_path / "run"):       # free again
        pass


def test_a_killed_holder_releases_the_lock(tmp_path):
    folder = tmp_path / "run"
    code = textwrap.dedent(f"""
        import sys, time
        from flightcore.run_folder import RunFolderLock
        RunFolderLock({str(folder)!r}).acquire()
        print("locked", flush=True)
        time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(RunFolderError, match=rf"in use by PID {p.pid}"):
            RunFolderLock(folder).acquire()
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert (folder / LOCK_NAME).read_text().strip() == str(p.pid)     # the stale file stays ...
    with RunFolderLock(folder) as lock:                                  # ... and is locked again
        assert lock.path.read_text() == f"{os.getpid()}\n"


# ------------------------------------------------------------------------------------------
# overwrite


@pytest.mark.parametrize("marker", ["metrics.json", "flight.tlog"])
def test_a_finished_run_is_replaced_only_with_overwrite(tmp_path, marker):
    (tmp_path / marker).write_text("old")
    (tmp_path / "notes.txt").write_text("mine")
    own = ("flight.tlog", "metrics.json", "plant.log")
    with pytest.raises(RunFolderError, match=rf"holds a finished run \({marker}\); give --overwrite"):
        prepare_run_folder(tmp_path, own, overwrite=False)
    assert (tmp_path / marker).read_text() == "old"
    assert prepare_run_folder(tmp_path, own, overwrite=True) == [marker]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]   # nothing else deleted


def test_an_unfinished_folder_is_reused_without_overwrite(tmp_path):
    (tmp_path / "plant.log").write_text("half a run")
    assert prepare_run_folder(tmp_path, ("plant.log", "metrics.json"), overwrite=False) == ["plant.log"]


def test_run_folder_error_is_a_config_error():
    assert issubclass(RunFolderError, ConfigError)


# ------------------------------------------------------------------------------------------
# write_atomic


def test_write_atomic_replaces_the_whole_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "metrics.json"
    p.write_text("old")
    write_atomic(p, '{"a": 1}\n')
    assert p.read_text() == '{"a": 1}\n'
    write_atomic(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    assert [x.name for x in tmp_path.iterdir()] == ["metrics.json"]
    mask = os.umask(0o027)
    try:
        write_atomic(tmp_path / "new.toml", "x")        # a new file: 0o666 & ~umask, as open() gives
        assert (tmp_path / "new.toml").stat().st_mode & 0o777 == 0o640
        (tmp_path / "new.toml").chmod(0o604)
        write_atomic(tmp_path / "new.toml", "y")        # a replaced file keeps its mode
        assert (tmp_path / "new.toml").stat().st_mode & 0o777 == 0o604
    finally:
        os.umask(mask)


def test_write_atomic_on_a_full_disk_is_complete_or_absent(tmp_path):
    with tmpfs(tmp_path / "full", "64k") as d:
        big = b"x" * 200_000
        with pytest.raises(WriteError) as info:
            write_atomic(d / "metrics.json", big)
        assert str(info.value) == f"cannot write {d / 'metrics.json'}: No space left on device"
        assert "\n" not in str(info.value)
        assert list(d.iterdir()) == []                     # absent, and no temporary left
        write_atomic(d / "metrics.json", b"small")
        with pytest.raises(WriteError):
            write_atomic(d / "metrics.json", big)
        assert (d / "metrics.json").read_bytes() == b"small"   # the previous one, complete
        assert [x.name for x in d.iterdir()] == ["metrics.json"]


def test_write_atomic_with_an_injected_enospc(tmp_path, monkeypatch):
    # The same contract without a mount: fsync raising ENOSPC (as a delayed-allocation file
    # system reports a full disk).
    import errno

    def full(_fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    p = tmp_path / "scenario.toml"
    p.write_text("previous")
    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(WriteError, match=r"^cannot write .*scenario.toml: No space left on device$"):
        write_atomic(p, "new")
    assert p.read_text() == "previous"
    assert [x.name for x in tmp_path.iterdir()] == ["scenario.toml"]
