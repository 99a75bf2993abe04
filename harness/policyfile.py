"""An exported policy file: one seed's actor weights in safetensors, with what checks them against
their run's config.json.

    <run>/policy/step_<N>.safetensors
        tensors   the actor's state dict (`policy_state(lane)["actor"]`), as trained: the weights
                  that `act(obs, explore=False)` reads, with no critic, optimizer or replay
        metadata  format, agent, base_agent, task, seed, step, config_hash, obs_dim, act_dim,
                  hidden, and sha256: the digest of the tensors' names, dtypes, shapes and bytes

A safetensors file is a JSON header and raw tensor bytes, so reading one runs no code (no pickle)
and anything else fails to parse. Every metadata field must equal what the run's config.json and
task say, and the tensors their digest and the agent's own names, shapes and dtypes: a file of
another run, seed or configuration, or one damaged or edited, is refused in one line.
"""

import hashlib
import json
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save

from harness import untrusted
from harness.errors import UserError
from harness.store import atomic_write

FORMAT = "harness-policy-1"
SUFFIX = ".safetensors"


def digest(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 of every tensor's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.flatten().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def expected(meta: dict, step: int, obs_dim: int, act_dim: int) -> dict[str, str]:
    """The metadata a policy file of this run at `step` holds, but for its digest."""
    return {"format": FORMAT, "agent": str(meta["agent"]), "base_agent": str(meta.get("base_agent", meta["agent"])),
            "task": str(meta["task"]), "seed": str(meta["seed"]), "step": str(step),
            "config_hash": str(meta.get("config_hash")), "obs_dim": str(obs_dim), "act_dim": str(act_dim),
            "hidden": str(meta["config"].get("hidden"))}


def write(path: Path, actor: dict[str, torch.Tensor], meta: dict, step: int, obs_dim: int, act_dim: int) -> None:
    """The actor's weights of the run `meta` (its config.json) at `step`, as a policy file at `path`."""
    tensors = {name: t.detach().cpu().contiguous().clone() for name, t in actor.items()}
    blob = save(tensors, metadata={**expected(meta, step, obs_dim, act_dim), "sha256": digest(tensors)})
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(sorted_metadata(blob)))


def sorted_metadata(blob: bytes) -> bytes:
    """`blob` with its metadata's keys in sorted order, so one policy is always one file's bytes.

    safetensors writes the metadata from a hash map, in another order each call (safetensors issue
    #584), so every re-export would rewrite a committed policy file with other bytes. The header is
    an 8-byte little-endian length and JSON, padded with spaces to a multiple of 8 as safetensors
    pads it; the tensors' offsets count from the header's end, so they stay as they are."""
    size = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8:8 + size])
    header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
    text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + blob[8 + size:]


def read(path: Path, meta: dict, step: int, obs_dim: int, act_dim: int, fresh: dict) -> dict:
    """The state for `load_policy_state`: `fresh` (a new one-seed agent's `policy_state(0)`) with
    the file's actor in place of its own, or a UserError saying in one line why the file does not fit."""
    where = path.parent.parent / "config.json"
    try:
        untrusted.read(path, untrusted.DATA_LIMIT)  # a plain file of bounded size before safetensors maps it
        with safe_open(path, framework="pt") as f:
            found = f.metadata() or {}
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except untrusted.Refused as e:
        raise UserError(str(e)) from None
    except (SafetensorError, OSError, ValueError) as e:
        raise UserError(f"{path} is not a policy file (not safetensors: {e})".splitlines()[0]) from None
    if found.get("format") != FORMAT:
        raise UserError(f"{path} is not a harness policy file (its format is {found.get('format')!r}, "
                        f"this harness reads {FORMAT!r})")
    for key, value in expected(meta, step, obs_dim, act_dim).items():
        if found.get(key) != value:
            raise UserError(f"{path} does not fit {where}: its {key} is {found.get(key)!r}, the run's is {value!r}")
    if found.get("sha256") != digest(tensors):
        raise UserError(f"{path}: its weights do not match their digest (the file was damaged or edited)")
    own = fresh["actor"]
    if set(tensors) != set(own):
        odd = sorted(set(tensors) ^ set(own))[0]
        holder = "the file" if odd in tensors else "the agent"
        raise UserError(f"{path} does not fit {where}: tensor {odd} is in {holder} only")
    for name, t in own.items():
        if tensors[name].shape != t.shape or tensors[name].dtype != t.dtype:
            raise UserError(f"{path} does not fit {where}: tensor {name} is {tensors[name].dtype} "
                            f"{tuple(tensors[name].shape)}, the agent's is {t.dtype} {tuple(t.shape)}")
    return {**fresh, "actor": tensors}
