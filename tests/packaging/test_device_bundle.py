"""benchmarks/device_bundle.py: what it exports, and the device commands the guide quotes."""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _bundle():
    spec = importlib.util.spec_from_file_location(
        "device_bundle", ROOT / "benchmarks" / "device_bundle.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_guide_quotes_the_commands_the_script_rehearses():
    bundle = _bundle()
    guide = (ROOT / "docs" / "guide.md").read_text().splitlines()
    assert bundle.DEVICE_SETUP in guide and bundle.DEVICE_RUN in guide
    # The rehearsal is the device's run with the CPU and a small budget, nothing else changed.
    assert bundle.REHEARSAL_RUN.startswith(bundle.DEVICE_RUN.split(" --device")[0])
    assert "/tmp/site" in bundle.DEVICE_SETUP  # the rehearsal redirects exactly this path


def test_export_holds_the_committed_tree_only(tmp_path):
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    tracked = subprocess.run(
        ["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", "HEAD"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    exported = _bundle().export_head(tmp_path / "tree")
    files = sorted(str(p.relative_to(exported)) for p in exported.rglob("*") if p.is_file())
    assert files == sorted(tracked)
    # The extension modules built for this machine's Python never travel into the device build.
    assert not any(name.endswith(".so") for name in files)
