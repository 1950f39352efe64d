"""Saving and loading SurfelRegNet checkpoints, and the bundled weights.

A checkpoint is two files with the same stem: ``NAME.pt`` (``torch.save`` of plain types and
tensors, read back with ``weights_only=True``) and ``NAME.json`` beside it (format, surfelcore
version, architecture config and its digest, SHA-256 of the ``.pt``, free-form metadata). The
bundled weights live in ``surfelcore/nn/weights/surfelregnet-<version>.pt`` (with their ``.json``).
Torch is imported only when a function here runs.

A checkpoint is untrusted input: it is read with ``weights_only=True`` (no code runs), its
``.json`` must be there and match it (SHA-256, architecture) unless the caller opts out with
``verify=False``, its config must lie in ModelConfig's bounds, and the network is first built
on torch's "meta" device (no memory) to check that the stored weights fit it, so that a
config alone never makes ``load_model`` allocate more than the file holds.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..surfels._validation import as_path, boolean

if TYPE_CHECKING:
    from ._model import SurfelRegNet

__all__ = [
    "CHECKPOINT_FORMAT",
    "WEIGHTS_VERSION",
    "bundled_weights_name",
    "load_model",
    "save_model",
]

CHECKPOINT_FORMAT = "surfelcore.SurfelRegNet"
FORMAT_VERSION = 1
WEIGHTS_VERSION = "v3"
"""Version of the bundled weights that :func:`load_model` loads by default."""
BUNDLED_VERSIONS = ("v1", "v2", "v3")
"""Every version of weights that ships in the package (``load_model(version=...)``)."""


def bundled_weights_name(version: str | None = None) -> str:
    """File name of bundled weights inside ``surfelcore/nn/weights/`` (default version:
    :data:`WEIGHTS_VERSION`)."""
    version = WEIGHTS_VERSION if version is None else version
    if version not in BUNDLED_VERSIONS:
        raise ValueError(f"version must be one of {BUNDLED_VERSIONS}, got {version!r}")
    return f"surfelregnet-{version}.pt"


def metadata_path(path: Path) -> Path:
    return path.with_suffix(".json")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _weights_path(path: Path) -> Path:
    """``path`` with the ``.pt`` suffix: a ``.pt``/``.pth`` suffix is replaced, anything else
    kept and ``.pt`` appended ("model.v1" and "model.v2" both became "model.pt", and
    "surfelregnet-0.6.3" became "surfelregnet-0.6.pt")."""
    if not path.name or path.name in (".", ".."):
        raise ValueError(f"path must name a file, got {str(path)!r}")
    if path.is_dir():
        raise ValueError(f"path {str(path)!r} is a folder; name the weights file in it")
    out = path.with_suffix(".pt") if path.suffix.lower() in (".pt", ".pth") else Path(f"{path}.pt")
    if out.is_dir():
        raise ValueError(f"path: {str(out)!r} is a folder, not a weights file")
    return out


def save_model(
    model: SurfelRegNet, path: str | os.PathLike[str], metadata: dict[str, Any] | None = None
) -> Path:
    """Write ``model`` to ``path`` (``.pt``) and its config/metadata to the ``.json`` beside it.

    Parameters
    ----------
    model : surfelcore.nn.SurfelRegNet
    path : str or os.PathLike
        Target file: a ``.pt`` or ``.pth`` suffix becomes ``.pt``, any other name gets ``.pt``
        appended (``"model.v1"`` -> ``model.v1.pt``). Parent folders are created.
    metadata : dict, optional
        JSON-serialisable training information (data set, steps, metrics...).

    Returns
    -------
    pathlib.Path
        The ``.pt`` file written.

    Raises
    ------
    TypeError
        When ``model`` is not a SurfelRegNet or ``metadata`` is not JSON-serialisable.
    ValueError
        When a weight holds NaN or Inf (``load_model`` would refuse the file).
    """
    import torch

    from .. import __version__
    from ._model import SurfelRegNet

    if not isinstance(model, SurfelRegNet):
        raise TypeError(f"model must be a surfelcore.nn.SurfelRegNet, got {type(model).__name__}")
    metadata = {} if metadata is None else metadata
    if not isinstance(metadata, dict):
        raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}")
    try:  # NaN is no JSON: the sidecar would hold a token strict readers refuse
        metadata = json.loads(json.dumps(metadata, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise TypeError(f"metadata must be JSON-serialisable: {exc}") from None
    path = _weights_path(as_path(path, "path"))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a parent that is a file said FileExistsError with no context
        raise OSError(f"path: cannot create the folder of {path}: {exc}") from None
    config = model.config.to_dict()
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    for name, tensor in state.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            # load_model refuses such weights: a diverged run's export could never be read back
            raise ValueError(f"model's {name} holds NaN or Inf: not saved (it could not load)")
    checkpoint = {
        "format": CHECKPOINT_FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config,
        "config_digest": model.config.digest(),
        "state_dict": state,
        "metadata": metadata,
    }
    try:
        torch.save(checkpoint, path)
    except (OSError, RuntimeError) as exc:  # torch's "[enforce fail ...] open file failed"
        raise OSError(f"path: cannot write {path}: {str(exc).splitlines()[0]}") from None
    info = {
        "format": CHECKPOINT_FORMAT,
        "format_version": FORMAT_VERSION,
        "surfelcore_version": __version__,
        "weights_file": path.name,
        "weights_sha256": _sha256(path),
        "config_digest": model.config.digest(),
        "num_parameters": sum(p.numel() for p in model.parameters()),
        "config": config,
        "metadata": metadata,
    }
    metadata_path(path).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    return path


def _read_checkpoint(path: Path) -> dict[str, Any]:
    import torch

    try:
        with warnings.catch_warnings():  # torch's pickle-protocol warning for a foreign file
            warnings.simplefilter("ignore", UserWarning)
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # zip/pickle/unsupported-type errors all mean "not our file"
        # Not torch's text: it advises weights_only=False, which would run the file's code.
        raise ValueError(
            f"{path} is not a readable surfelcore checkpoint (torch.load with weights_only=True "
            f"refused it: {type(exc).__name__}; surfelcore never loads one that runs code)"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a surfelcore checkpoint (no format {CHECKPOINT_FORMAT!r})")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path} has checkpoint format version {ckpt.get('format_version')!r}; this "
            f"surfelcore reads version {FORMAT_VERSION}"
        )
    for key in ("config", "state_dict"):
        if not isinstance(ckpt.get(key), dict):
            raise ValueError(f"{path} is missing its {key!r}")
    return ckpt


def _check_sidecar(path: Path, ckpt: dict[str, Any], verify: bool) -> None:
    side = metadata_path(path)
    if not side.is_file():
        if verify:
            raise ValueError(
                f"{path} has no {side.name} beside it, so its integrity (SHA-256) and "
                "architecture cannot be verified; save checkpoints with surfelcore.save_model, "
                "or pass load_model(path, verify=False) to load this one unverified"
            )
        return
    try:
        info = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{side} (config beside {path.name}) is not valid JSON: {exc}") from None
    if not isinstance(info, dict):
        raise ValueError(f"{side} must hold a JSON object")
    if verify:
        missing = [key for key in ("weights_sha256", "config") if key not in info]
        if missing:
            raise ValueError(
                f"{side} lacks {missing}, so {path.name} cannot be verified; pass "
                "load_model(path, verify=False) to load it unverified"
            )
    if "weights_sha256" in info and info["weights_sha256"] != _sha256(path):
        raise ValueError(f"{path} does not match the SHA-256 recorded in {side} (corrupt file?)")
    if "config" in info and info["config"] != ckpt["config"]:
        raise ValueError(f"{side} describes a different architecture than {path}")


def _device(map_location: object, name: str = "map_location") -> Any:
    """``map_location`` as a torch.device that exists here, or ValueError/TypeError naming it
    (``name``: the argument it came as)."""
    import torch

    if isinstance(map_location, bool) or not isinstance(map_location, (str, torch.device)):
        raise TypeError(
            f"{name} must be a device string or torch.device, got {type(map_location).__name__}"
        )
    try:
        device = torch.device(map_location)
        torch.empty(0, device=device)  # "cuda" without a GPU, "cuda:7" with one...
    except (RuntimeError, AssertionError, ValueError) as exc:
        raise ValueError(
            f"{name} {map_location!r} is not a device torch can use here: {exc}"
        ) from None
    if device.type == "meta":
        raise ValueError(f"{name} 'meta' holds no data; use 'cpu' or a GPU")
    return device


def _check_fits(path: Path, config: Any, state: dict[str, Any]) -> None:
    """Build the network on the meta device (no memory) and compare its tensors' names and
    shapes with the stored ones, before the real build allocates anything."""
    import torch

    from ._model import SurfelRegNet

    with torch.device("meta"):
        skeleton = SurfelRegNet(config)
    expected = {k: tuple(v.shape) for k, v in skeleton.state_dict().items()}
    stored = {k: tuple(v.shape) for k, v in state.items() if isinstance(v, torch.Tensor)}
    if len(stored) != len(state) or stored != expected:
        missing = sorted(set(expected) - set(stored))[:3]
        extra = sorted(set(stored) - set(expected))[:3]
        shapes = [k for k in expected if k in stored and stored[k] != expected[k]][:3]
        raise ValueError(
            f"{path}: weights do not fit the stored config (missing {missing}, unexpected "
            f"{extra}, other shapes {shapes})"
        )
    # load_state_dict copies each tensor into the network's own dtype and drops the imaginary
    # part of a complex one (is_floating_point() is False for it, so its NaN went unchecked).
    dtypes = {k: v.dtype for k, v in skeleton.state_dict().items()}
    # A sparse (or other non-dense) tensor was torch's NotImplementedError ("Could not run
    # 'aten::ne.Scalar' with arguments from the 'SparseCPU' backend").
    sparse = [k for k, v in state.items() if v.layout != torch.strided]
    if sparse:
        raise ValueError(
            f"{path}: weights must be dense tensors, {sparse[0]} is {state[sparse[0]].layout}"
        )
    unreal = [k for k, v in state.items() if v.is_complex()]
    if unreal:
        raise ValueError(
            f"{path}: weights must be real tensors, {unreal[0]} is {state[unreal[0]].dtype}"
        )
    # A diverged or corrupted run: every pose would be NaN (register says so; predict did not).
    # Checked in the network's dtype: a float64 weight of 1e300, finite in the file, became Inf
    # in float32 and every pose NaN.
    broken = [
        k
        for k, v in state.items()
        if v.is_floating_point() and not bool(torch.isfinite(v.to(dtypes[k])).all())
    ]
    if broken:
        raise ValueError(
            f"{path}: weights hold NaN or Inf as the network's {dtypes[broken[0]]} "
            f"({len(broken)} tensors, e.g. {broken[0]})"
        )


def _load_file(path: Path, map_location: object, verify: bool) -> SurfelRegNet:
    from ._config import ModelConfig
    from ._model import SurfelRegNet

    device = _device(map_location)
    if not path.exists():
        # save_model(model, "best.pth") writes best.pt (and "model" model.pt): the same name
        # given back said only "no checkpoint at best.pth".
        try:
            written = _weights_path(path)
        except ValueError:  # a name save_model refuses too
            written = path
        found = written != path and written.is_file()
        hint = f"; save_model given that name wrote {written}: pass that" if found else ""
        raise FileNotFoundError(f"no checkpoint at {path}{hint}")
    if not path.is_file():
        raise ValueError(f"{path} is not a file")
    weights = path.with_suffix(".pt")
    if path.suffix.lower() == ".json" and weights.is_file():
        # The sidecar itself was "not a readable surfelcore checkpoint (... UnpicklingError)".
        raise ValueError(f"path {path} is the .json beside a checkpoint: pass {weights}")
    ckpt = _read_checkpoint(path)
    _check_sidecar(path, ckpt, verify)
    try:
        config = ModelConfig.from_dict(ckpt["config"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path} has an invalid config: {exc}") from None
    try:
        _check_fits(path, config, ckpt["state_dict"])
        model = SurfelRegNet(config)
    except (TypeError, ValueError) as exc:  # combinations the network itself refuses
        message = str(exc)
        raise ValueError(message if str(path) in message else f"{path}: {message}") from None
    try:
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path}: weights do not fit the stored config: {exc}") from None
    return model.to(device).eval()


def load_model(
    path: str | os.PathLike[str] | None = None,
    *,
    map_location: str | Any = "cpu",
    verify: bool = True,
    version: str | None = None,
) -> SurfelRegNet:
    """A :class:`surfelcore.nn.SurfelRegNet` with trained weights, in eval mode.

    Parameters
    ----------
    path : str or os.PathLike, optional
        A checkpoint written by :func:`save_model`. Default: the weights bundled with the
        package (``surfelcore/nn/weights/surfelregnet-<version>.pt``, read via
        ``importlib.resources``).
    map_location : str or torch.device
        Device for the model ("cpu", "cuda", "cuda:1"...); one torch cannot use here is a
        ValueError naming it.
    verify : bool
        Refuse a checkpoint without its ``.json`` (or one that records no SHA-256 or config),
        whose integrity cannot be checked. ``verify=False`` loads such a ``.pt`` all the same
        (it is still read with ``weights_only=True``: no code in it runs); a ``.json`` that is
        there is always checked.
    version : str, optional
        Which bundled weights (one of :data:`BUNDLED_VERSIONS`; default
        :data:`WEIGHTS_VERSION`) when ``path`` is None.

    Returns
    -------
    SurfelRegNet

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist, or (``path=None``) no trained weights ship with this version.
    ValueError
        The file is corrupt, not a surfelcore checkpoint, disagrees with its ``.json``, has no
        ``.json`` (with ``verify=True``), or its config is out of ModelConfig's bounds.
    """
    verify = boolean(verify, "verify")
    if path is not None:
        if version is not None:
            raise ValueError("pass path or version, not both")
        checked = as_path(path, "path")
        if not os.fspath(path):  # "" was Path("."): ". is not a file"
            raise ValueError("path must not be empty (a checkpoint file, or None for the bundled)")
        return _load_file(checked, map_location, verify)
    from .. import __version__

    name = bundled_weights_name(version)
    resource = resources.files("surfelcore.nn").joinpath("weights", name)
    if not resource.is_file():
        raise FileNotFoundError(
            f"surfelcore {__version__} has no bundled registration weights (looked for "
            f"surfelcore/nn/weights/{name}; a broken install?). Load a checkpoint with "
            "load_model(path), or build an untrained network with surfelcore.nn.SurfelRegNet() "
            "for API tests."
        )
    with resources.as_file(resource) as file:
        return _load_file(Path(file), map_location, verify)
