"""Shared fixtures: the real scans in ../shared/data (skipped with a reason when absent)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
# Where the surfelcore under test lives (site-packages, or a source tree on PYTHONPATH): child
# processes of the tests get it first on their path, so they test the same build.
PACKAGE_PARENT = str(Path(importlib.util.find_spec("surfelcore").origin).resolve().parents[1])
SHARED_DATA = Path(
    os.environ.get("SURFELCORE_DATA")
    or os.environ.get("SURFELCORE_SHARED_DATA")  # the deprecated name
    or REPO.parent / "shared" / "data"
)


@pytest.fixture(autouse=True)
def seeded_torch():
    """Every test starts from torch seed 0. torch seeds its default generator at random in each
    process, so a test that builds an untrained network got another one on every run (one
    compared near-tied scores across precisions and failed about one run in sixteen). Only
    when the test's module has imported torch: the NumPy-only tests never load it."""
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(0)
    yield


def shared_file(*parts: str) -> Path:
    path = SHARED_DATA.joinpath(*parts)
    if not path.is_file():
        pytest.skip(f"real scan {path} is not available (../shared/data is missing)")
    return path


def load_bin(path: Path) -> np.ndarray:
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


@pytest.fixture(scope="session")
def kitti_scan() -> np.ndarray:
    """KITTI HDL-64E scan 000000 (123,389 points), (N, 4) float32."""
    return load_bin(shared_file("kitti", "000000.bin"))


@pytest.fixture(scope="session")
def kitti_scan_000049() -> np.ndarray:
    """KITTI HDL-64E scan 000049 (120,258 points), (N, 4) float32."""
    return load_bin(shared_file("kitti", "000049.bin"))


@pytest.fixture(scope="session")
def hdl32_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """HDL-32E source and target scans ((N, 4) float32) and the reference T_target_source."""
    src = load_bin(shared_file("hdl32", "source.bin"))
    tgt = load_bin(shared_file("hdl32", "target.bin"))
    return src, tgt, np.loadtxt(shared_file("hdl32", "T_target_source.txt"))


@pytest.fixture(scope="module")
def hdl32_surfels(hdl32_pair):
    """Surfels (make_surfels defaults) of the HDL-32E pair, and its reference pose."""
    import surfelcore

    src, tgt, T = hdl32_pair
    return surfelcore.make_surfels(src), surfelcore.make_surfels(tgt), T


@pytest.fixture(scope="session")
def hdl32_scan() -> np.ndarray:
    """HDL-32E scan (64,685 points), (N, 4) float32 with 0-128 intensity."""
    return load_bin(shared_file("hdl32", "source.bin"))


def noisy_plane(
    n: int = 20000, seed: int = 0, noise: float = 0.005
) -> tuple[np.ndarray, np.ndarray]:
    """Points on a tilted plane in front of the sensor, and the plane's unit normal."""
    rng = np.random.default_rng(seed)
    normal = np.array([0.3, -0.2, 1.0])
    normal /= np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    ab = rng.uniform(-8.0, 8.0, size=(n, 2))
    centre = np.array([12.0, 3.0, -2.0])
    pts = centre + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, noise, (n, 1)) * normal
    return pts, normal


def small_correspondence_config(**changes: object):  # noqa: ANN201 (a ModelConfig: needs torch)
    """A small correspondence-head architecture that trains and runs in seconds."""
    from surfelcore.nn import LayerConfig, ModelConfig

    layers = (LayerConfig(8, 2, 0.25, 16), LayerConfig(16, 2, 0.4, 16), LayerConfig(32, 2, 0.6, 16))
    defaults = dict(
        num_points=128,
        layers=layers,
        descriptor_channels=32,
        attention_channels=32,
        head_hidden=16,
        head="correspondence",
        corr_channels=16,
        corr_descriptor=16,
        corr_top_k=32,
    )
    return ModelConfig(**{**defaults, **changes})


def one_error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The one line a failed ``surfelcore COMMAND`` printed on stderr (log lines aside), checked
    to be the CLI's error line and no traceback."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith(("INFO ", "WARNING "))]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"surfelcore {command}: error: "), err
    assert "Traceback" not in err
    return lines[0]


#: A training run of seconds: two simulated train pairs, one val pair, 128 points, one thread.
TINY_TRAINING = dict(
    train_pairs=2,
    val_pairs=1,
    azimuth_step_deg=1.5,
    val_every=2,
    checkpoint_every=2,
    log_every=1,
    model={"num_points": 128},
    warmup_steps=2,
    threads=1,
)
