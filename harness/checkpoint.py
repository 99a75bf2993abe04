"""Checkpoints: the state of a run group, and single-file saved policies, both checksummed.

A group checkpoint is a folder: `state.pt` (weights, optimizers, generators, counters, the
stored rows), one `.npy` file per replay field, and `manifest.json` with the SHA-256 of each.
The replay goes to `.npy` straight from the buffer and comes back straight into it (`NpyFile`),
never through an in-memory copy, so saving or resuming a 2 GB humanoid replay costs no extra 2 GB. Saving keeps the previous good
checkpoint as `<name>.prev` until the new one is complete; a torn or corrupt checkpoint fails
its checksum and the previous one is used, with a warning.

Loading uses `torch.load(weights_only=True)` and reads `.npy` files of plain dtypes only: a
checkpoint from someone else's results folder holds tensors and plain data, never code. Its
files are read only where they are plain files (`untrusted.open_plain`); whatever stands where
a checkpoint folder goes and is not one is replaced by the next save.
"""

import hashlib
import io
import json
import os
import pickle
import shutil
import warnings
from pathlib import Path

import numpy as np
import torch

from harness import untrusted
from harness.store import atomic_write

HEADER = 64  # hex digits of the SHA-256 of a single-file checkpoint's payload
MANIFEST = "manifest.json"


def capture(parts: dict[str, object]) -> dict:
    """Plain-data state of modules, optimizers, tensors and lists of generators."""
    out = {}
    for name, part in parts.items():
        if isinstance(part, torch.Tensor):
            out[name] = part.detach().clone()
        elif isinstance(part, list):
            out[name] = [g.get_state() for g in part]
        else:
            out[name] = part.state_dict()
    return out


def restore(parts: dict[str, object], state: dict) -> None:
    """Inverse of `capture`, in place, so references held elsewhere stay valid. A ValueError or
    RuntimeError where `state` is of other shapes than `parts`: a tensor would broadcast, a list of
    generators restore in part, an optimizer take moments of the wrong size without a word."""
    for name, part in parts.items():
        saved = state[name]
        if isinstance(part, torch.Tensor):
            if not isinstance(saved, torch.Tensor) or saved.shape != part.shape:
                raise ValueError(f"{name} has shape {tuple(getattr(saved, 'shape', ()))}, not {tuple(part.shape)}")
            with torch.no_grad():
                part.copy_(saved)
        elif isinstance(part, list):
            if len(saved) != len(part):
                raise ValueError(f"{name} holds {len(saved)} generator states for {len(part)}")
            for g, s in zip(part, saved):
                g.set_state(s)
        else:
            part.load_state_dict(saved)
            if isinstance(part, torch.optim.Optimizer):
                _check_moments(name, part)


def _check_moments(name: str, optimizer: torch.optim.Optimizer) -> None:
    for group in optimizer.param_groups:
        for param in group["params"]:
            for key, value in optimizer.state.get(param, {}).items():
                if isinstance(value, torch.Tensor) and value.dim() and value.shape != param.shape:
                    raise ValueError(f"{name}: {key} has shape {tuple(value.shape)}, its parameter "
                                     f"{tuple(param.shape)}")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with untrusted.open_plain(path) as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _siblings(path: Path) -> tuple[Path, Path]:
    return path.with_name(path.name + ".new"), path.with_name(path.name + ".prev")


def _is_folder(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink()


def _discard(path: Path) -> None:
    """Remove a checkpoint folder, or whatever else stands in its place (a link itself, not its target)."""
    if _is_folder(path):
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def save(path: Path, state: dict, arrays: dict[str, torch.Tensor]) -> None:
    """Write a group checkpoint folder at `path`; the previous one becomes `<path>.prev`."""
    new, prev = _siblings(path)
    _discard(new)
    new.mkdir(parents=True)
    buffer = io.BytesIO()  # serialised in memory (no replay in it: small), so a full disk is an OSError
    torch.save(state, buffer)
    (new / "state.pt").write_bytes(buffer.getvalue())
    for name, tensor in arrays.items():
        np.save(new / f"{name}.npy", tensor.detach().cpu().numpy(), allow_pickle=False)
    digests = {}
    for f in sorted(new.iterdir()):
        _fsync(f)
        digests[f.name] = _sha256(f)
    # The manifest is written last: a folder without one was never finished.
    atomic_write(new / MANIFEST, lambda tmp: Path(tmp).write_text(json.dumps(digests, indent=1)))
    _discard(prev)
    if _is_folder(path):
        os.replace(path, prev)
    else:
        _discard(path)
    os.replace(new, path)


class NpyFile:
    """A checkpoint's `.npy` array, read straight into memory the caller owns, one seed (the first
    dimension's slice) at a time: neither a memory map nor a copy, so a resume's peak memory is
    the replay itself. An array of Python objects (pickles) is refused when the file is opened."""

    def __init__(self, path: Path) -> None:
        self.path = path
        with untrusted.open_plain(path) as f:
            version = np.lib.format.read_magic(f)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            self.shape, fortran, self.dtype = read_header(f)
            self.offset = f.tell()
        if fortran or self.dtype.hasobject or not self.shape:
            raise ValueError(f"{path.name} is not a plain C-ordered array")

    def read_lane(self, lane: int, out: np.ndarray) -> None:
        """Copy `array[lane]` into `out`, a C-contiguous array of the same shape and dtype."""
        if out.shape != self.shape[1:] or out.dtype != self.dtype or not out.flags.c_contiguous:
            raise ValueError(f"{self.path.name}: lane of shape {self.shape[1:]} {self.dtype} does not fit "
                             f"{out.shape} {out.dtype}")
        with untrusted.open_plain(self.path) as f:
            f.seek(self.offset + lane * out.nbytes)
            if f.readinto(memoryview(out).cast("B")) != out.nbytes:
                raise ValueError(f"{self.path.name} is shorter than its header says")


def _read(path: Path) -> tuple[dict, dict[str, NpyFile]] | None:
    if not path.exists():
        return None
    if not _is_folder(path):
        warnings.warn(f"checkpoint {path} is not a folder; ignoring it", stacklevel=3)
        return None
    try:
        digests = untrusted.load_json(path / MANIFEST)
        if not isinstance(digests, dict):
            raise ValueError(f"{MANIFEST} is not an object")
        files = {p.name for p in path.iterdir()} - {MANIFEST}
        if files != set(digests) or any(_sha256(path / f) != d for f, d in digests.items()):
            raise ValueError("checksum mismatch")
    except (OSError, ValueError) as e:
        warnings.warn(f"checkpoint {path} is corrupt or incomplete ({e}); ignoring it", stacklevel=3)
        return None
    try:
        with untrusted.open_plain(path / "state.pt") as f:
            state = torch.load(f, weights_only=True)
        arrays = {f.removesuffix(".npy"): NpyFile(path / f) for f in digests if f.endswith(".npy")}
    except (pickle.UnpicklingError, ValueError, EOFError, RuntimeError) as e:  # torch's for a torn or foreign file
        warnings.warn(f"checkpoint {path} is not weights and plain data; refusing it ({first_line(e)})", stacklevel=3)
        return None
    return state, arrays


def load(path: Path) -> tuple[dict, dict[str, NpyFile]] | None:
    """The newest intact group checkpoint at `path` (or its `.prev`): (state, replay arrays)."""
    found = _read(path)
    if found is None:
        found = _read(_siblings(path)[1])
        if found is not None and path.exists():
            warnings.warn(f"resuming from the previous checkpoint {path.name}.prev", stacklevel=2)
    return found


def remove(path: Path) -> None:
    for p in (path, *_siblings(path)):
        _discard(p)


def write_file(path: Path, state: dict) -> None:
    """A small checksummed single-file checkpoint (a saved policy): SHA-256 header + torch payload."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    payload = buffer.getvalue()

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(hashlib.sha256(payload).hexdigest().encode())
            f.write(payload)

    atomic_write(path, write)


def read_file(path: Path) -> dict | None:
    """A single-file checkpoint, or None (with a warning) if it is missing, corrupt or holds code."""
    try:
        blob = untrusted.read(path, untrusted.DATA_LIMIT)
    except FileNotFoundError:
        return None
    except untrusted.Refused as e:
        warnings.warn(f"{e}; ignoring it", stacklevel=2)
        return None
    digest, payload = blob[:HEADER], blob[HEADER:]
    if hashlib.sha256(payload).hexdigest().encode() != digest:
        warnings.warn(f"{path} is corrupt (checksum mismatch); ignoring it", stacklevel=2)
        return None
    try:
        return torch.load(io.BytesIO(payload), weights_only=True)
    except (pickle.UnpicklingError, EOFError, RuntimeError) as e:  # torch's for a torn or foreign payload
        warnings.warn(f"{path} is not weights and plain data; refusing it ({first_line(e)})", stacklevel=2)
        return None


def first_line(e: BaseException) -> str:
    """torch's refusal, without the page of advice that follows its first line."""
    return next((line.strip() for line in str(e).splitlines() if line.strip()), type(e).__name__)
