"""Which arithmetic a run trains in: `precision = "auto"` (the default) becomes bf16 where the
training device has native bf16 matrix units and fp32 elsewhere, decided once, by planning,
so that a run's stored configuration and its hash hold the concrete value."""

import contextlib
import warnings
from pathlib import Path

import torch

from harness.errors import UserError

CPUINFO = Path("/proc/cpuinfo")


def native_bf16(device: str, cpuinfo: Path = CPUINFO) -> bool:
    """Whether `device` (cpu or cuda) multiplies bf16 matrices in hardware: AMX tiles on an x86
    CPU, tensor cores on a CUDA GPU of compute capability 8.0 (Ampere) or later.

    bf16 pays only there (docs/performance.md measures it); without such units bf16 is emulated,
    slower than fp32 and with other numerics for nothing. AVX-512 bf16 alone converts and dots vectors, it is no matrix unit.
    """
    if device == "cuda":
        return torch.cuda.get_device_capability()[0] >= 8
    if device != "cpu":
        raise ValueError(f"device must be cpu or cuda, got {device!r}")
    try:
        text = cpuinfo.read_text()
    except FileNotFoundError:  # not Linux: no flags to read
        return False
    return any(line.startswith("flags") and "amx_bf16" in line.partition(":")[2].split()
               for line in text.splitlines())


def concrete(cfg: dict, device: str) -> dict:
    """`cfg` with precision `auto` replaced by what `device` runs natively; fp32 and bf16 stay."""
    if cfg["precision"] != "auto":
        return cfg
    if device == "cuda" and not torch.cuda.is_available():
        # Only under Ray can a driver without a GPU plan --device cuda groups.
        raise UserError("precision auto with --device cuda needs a CUDA device here to tell whether it has "
                        "bf16 tensor cores; give --set precision=bf16 or --set precision=fp32")
    return {**cfg, "precision": "bf16" if native_bf16(device) else "fp32"}


def warn_if_emulated(precision: str, device: str) -> None:
    """A one-line warning where bf16 is asked for on a CPU that would only emulate it: there it is
    no speed-up but a slowdown of one to two orders of magnitude (a 256x256 matmul took 43x
    fp32's time on an AVX2-only AMD EPYC), which a user would otherwise find hours into a run."""
    if precision == "bf16" and device == "cpu" and not native_bf16("cpu"):
        warnings.warn("precision bf16 on a CPU without AMX bf16 units: torch emulates it, many times slower than "
                      "fp32 (precision auto picks fp32 here)", stacklevel=2)


def autocast(cfg: dict, device: torch.device) -> contextlib.AbstractContextManager:
    """bf16 autocast for one update, or one act or evaluation call (in training and in a recording
    of a saved policy alike); fp32 is a no-op. Planning resolves `auto`, so meeting it here is a
    bug, not a choice to make."""
    if cfg["precision"] == "bf16":
        # Autocast's weight cache keeps a parameter's bf16 copy until the region ends, and an
        # optimizer step does not invalidate it: the actor's loss would then see the critic from
        # before its step. Without the cache each forward casts the current weights; it cost no
        # measurable time here.
        return torch.autocast(device.type, dtype=torch.bfloat16, cache_enabled=False)
    if cfg["precision"] == "fp32":
        return contextlib.nullcontext()
    raise ValueError(f"precision {cfg['precision']!r} reached autocast; planning resolves it to fp32 or bf16")
