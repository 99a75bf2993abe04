"""keep_freed_memory: an update's freed activations are reused instead of faulted in again."""

import subprocess
import sys

import pytest

COUNT_FAULTS = """
import resource, sys, torch
from agents import AGENTS
from harness.seeding import agent_streams
from harness.malloc import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
torch.set_num_threads(1)
cls, defaults = AGENTS["sac"].cls, AGENTS["sac"].defaults
agent = cls(*agent_streams(list(range(5))), 24, 6, dict(defaults), torch.device("cpu"))
batch = {"obs": torch.randn(5, 256, 24), "action": torch.rand(5, 256, 6) * 2 - 1, "reward": torch.rand(5, 256),
         "next_obs": torch.randn(5, 256, 24), "not_done": torch.ones(5, 256)}
for _ in range(5):
    agent.update(batch)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    agent.update(batch)
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10)
"""


def faults_per_update(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", COUNT_FAULTS, mode], capture_output=True, text=True, check=True)
    return float(out.stdout)


@pytest.mark.slow  # two fresh processes, each importing torch and building a 5-seed SAC
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt and ru_minflt are glibc/Linux")
def test_freed_activations_stop_page_faulting():
    # Measured here: about 1,400-1,900 minor faults per 5-seed update by default, 0-100 kept.
    default, kept = faults_per_update("default"), faults_per_update("keep")
    assert kept < default / 5, (default, kept)
