"""surfelcore._atomic.atomic_output: a temporary file beside the target, renamed over it."""

from __future__ import annotations

import contextlib
import os
import stat
import subprocess
import sys

import numpy as np
import pytest

from conftest import PACKAGE_PARENT
from surfelcore._atomic import atomic_output


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_the_target_appears_complete_and_alone(tmp_path):
    target = tmp_path / "out.txt"
    with atomic_output(target) as tmp:
        for k in range(1000):
            with tmp.open("a") as f:
                f.write(f"line {k}\n")
        assert not target.exists()  # nothing under the name until the block ends
    assert target.read_text() == "".join(f"line {k}\n" for k in range(1000))
    assert _names(tmp_path) == ["out.txt"]


def test_the_temporary_file_is_in_the_target_folder_hidden_with_its_suffix(tmp_path):
    target = tmp_path / "sub" / "cache.npz"
    target.parent.mkdir()
    with atomic_output(str(target)) as tmp:  # a str too
        assert tmp.parent == target.parent  # os.replace is atomic within one file system only
        assert tmp.is_file() and tmp.stat().st_size == 0
        assert tmp.name.startswith(".surfelcore-") and tmp.name.endswith(".tmp.npz")
        assert len(tmp.name) < 32  # a name of its own, not one built on the target's
        np.savez(tmp, a=np.arange(3))  # the suffix kept: np.savez appends none
        assert _names(target.parent) == [tmp.name]
    assert _names(target.parent) == ["cache.npz"]
    np.testing.assert_array_equal(np.load(target)["a"], np.arange(3))


def test_a_long_legal_name_is_written(tmp_path):
    target = tmp_path / ("b" * 250 + ".json")  # 255 characters, the most a name may have
    with atomic_output(target) as tmp:
        tmp.write_text("{}")
    assert target.read_text() == "{}" and _names(tmp_path) == [target.name]


@pytest.mark.parametrize("error", [RuntimeError("figure failed"), KeyboardInterrupt()])
def test_a_failure_in_the_write_leaves_the_old_target_and_no_temporary_file(tmp_path, error):
    target = tmp_path / "pose.txt"
    target.write_text("old")
    with pytest.raises(type(error)):
        with atomic_output(target) as tmp:
            tmp.write_text("half of the new")
            raise error
    assert target.read_text() == "old"
    assert _names(tmp_path) == ["pose.txt"]


def test_a_failure_before_any_target_leaves_nothing(tmp_path):
    target = tmp_path / "new.csv"
    with pytest.raises(ValueError, match="bad record"):
        with atomic_output(target) as tmp:
            tmp.write_text("header\n")
            raise ValueError("bad record")
    assert _names(tmp_path) == []


def test_an_os_error_about_the_temporary_file_names_the_target(tmp_path):
    target = tmp_path / "metrics.jsonl"
    with pytest.raises(FileExistsError) as e:
        with atomic_output(target) as tmp:
            tmp.open("x")  # an error naming the temporary file
    assert e.value.filename == str(target) and tmp.name not in str(e.value)
    assert _names(tmp_path) == []
    other = tmp_path / "missing.txt"
    with pytest.raises(FileNotFoundError) as e:  # one naming another file is kept as it was
        with atomic_output(target):
            other.read_text()
    assert e.value.filename == str(other)
    assert _names(tmp_path) == []


def test_a_missing_folder_is_an_error_naming_the_target(tmp_path):
    target = tmp_path / "missing" / "s.ply"
    with pytest.raises(FileNotFoundError) as e:
        with atomic_output(target):
            pytest.fail("the block ran")
    assert e.value.filename == str(target)


def test_a_failed_rename_keeps_what_stood_there_and_removes_the_temporary_file(tmp_path):
    target = tmp_path / "checkpoint.pt"
    target.mkdir()
    (target / "kept").write_text("kept")  # a folder that is not empty: no rename over it
    with pytest.raises(OSError) as e:
        with atomic_output(target) as tmp:
            tmp.write_bytes(b"weights")
    assert e.value.filename == str(target)
    assert _names(tmp_path) == ["checkpoint.pt"] and (target / "kept").read_text() == "kept"


def test_of_several_outputs_none_is_written_when_the_last_ones_rename_fails(tmp_path):
    # Nested, they are renamed last first: the last failing, the first is never renamed. (The
    # renames are not one step: a failure of an earlier one leaves the later ones written.)
    first, second = tmp_path / "a.txt", tmp_path / "b.txt"
    first.write_text("old a")
    second.mkdir()  # the second rename fails
    (second / "x").write_text("")
    with pytest.raises(OSError) as e:
        with contextlib.ExitStack() as stack:
            for path in (first, second):
                stack.enter_context(atomic_output(path)).write_text("new")
    assert e.value.filename == str(second)  # not renamed to the first output's name
    assert first.read_text() == "old a" and _names(tmp_path) == ["a.txt", "b.txt"]


def test_permissions_are_those_open_gives_or_the_old_file_had(tmp_path):
    umask = os.umask(0o022)
    try:
        target = tmp_path / "s.ply"
        with atomic_output(target) as tmp:
            assert stat.S_IMODE(tmp.stat().st_mode) == 0o600  # hidden while it is written
            tmp.write_bytes(b"new")
        assert stat.S_IMODE(target.stat().st_mode) == 0o644
        target.chmod(0o640)
        with atomic_output(target) as tmp:
            tmp.write_bytes(b"newer")
        assert stat.S_IMODE(target.stat().st_mode) == 0o640
    finally:
        os.umask(umask)


def test_a_symlink_at_the_target_is_replaced_not_written_through(tmp_path):
    real = tmp_path / "real.txt"
    real.write_text("real")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    with atomic_output(link) as tmp:
        tmp.write_text("new")
    assert not link.is_symlink() and link.read_text() == "new" and real.read_text() == "real"


def test_the_module_needs_no_torch():
    code = "import sys, surfelcore._atomic; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_the_process_umask_is_never_changed(tmp_path, monkeypatch):
    """The mode for a new file was read with os.umask(0) and set back: for that moment a file or
    folder any other thread made got 0o666 / 0o777 (the train cache builds pairs in threads)."""

    def no_umask(mask):  # noqa: ANN001, ANN202
        raise AssertionError(f"os.umask({mask:o}) called")

    old = os.umask(0o027)
    try:
        monkeypatch.setattr(os, "umask", no_umask)
        target = tmp_path / "new.txt"
        with atomic_output(target) as tmp:
            tmp.write_text("new")
        assert stat.S_IMODE(target.stat().st_mode) == 0o640  # 0o666 & ~0o027, by the kernel
    finally:
        monkeypatch.undo()
        os.umask(old)


_WITHOUT_ROOTS_BYPASS = [
    "setpriv",
    "--inh-caps=-dac_override,-dac_read_search,-fowner",
    "--bounding-set=-dac_override,-dac_read_search,-fowner",
]


@pytest.mark.parametrize("mode", [0o200, 0o000], ids=["0o200", "0o000"])
def test_a_target_its_owner_cannot_read_is_replaced(tmp_path, mode):
    """The data was synced through a read-only open after the target's mode was given to the
    temporary file: a write-only (0o200) or 0o000 output could no longer be replaced ("Permission
    denied"), where write_surfels had replaced it. Run without root's permission bypass."""
    import shutil

    target = tmp_path / "out.txt"
    target.write_text("old")
    target.chmod(mode)
    code = (
        "import sys; from surfelcore._atomic import atomic_output\n"
        "with atomic_output(sys.argv[1]) as tmp:\n    tmp.write_text('new')\n"
    )
    argv = [sys.executable, "-c", code, str(target)]
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv: permissions are not enforced")
        argv = _WITHOUT_ROOTS_BYPASS + argv
    env = {**os.environ, "PYTHONPATH": PACKAGE_PARENT}
    out = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
    assert out.returncode == 0, out.stderr
    assert stat.S_IMODE(target.stat().st_mode) == mode
    target.chmod(0o600)
    assert target.read_text() == "new"
