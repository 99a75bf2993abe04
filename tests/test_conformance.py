"""`harness check-agent`: the built-in agents keep every property docs/agents.md asks of an agent,
and an outside agent that breaks one fails it, with its first difference."""

import sys

import pytest

from agents import AGENTS
from conftest import POISONED, cli_main
from harness import conformance, registry

# Outside agents, each SAC but for the one rule it breaks.
BROKEN = POISONED + '''

class GlobalNoise(sac.SAC):
    """SAC whose exploration draws from torch's global generator, not from its seeds' own"""

    PARAMS = sac.PARAMS

    def act(self, obs, explore):
        action = super().act(obs, explore)
        return (action + 0.1 * torch.randn(action.shape)).clamp(-1, 1) if explore else action


class Forgetful(sac.SAC):
    """SAC whose checkpoint parts leave out its target critic"""

    PARAMS = sac.PARAMS

    def parts(self):
        return {k: v for k, v in super().parts().items() if k != "critic_target"}


class FlatQ(sac.SAC):
    """SAC whose q_value keeps a trailing dimension: [S, 1], not [S]"""

    PARAMS = sac.PARAMS

    def q_value(self, obs, act):
        return super().q_value(obs, act).unsqueeze(-1)
'''


@pytest.fixture
def broken(tmp_path, monkeypatch):
    (tmp_path / "broken.py").write_text(BROKEN)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "broken", raising=False)


def outcome(results: list[conformance.Result]) -> dict[str, bool]:
    return {r.name: r.passed for r in results}


@pytest.mark.parametrize("agent", list(AGENTS))
def test_every_built_in_agent_passes(agent):
    results = conformance.check(agent)
    assert all(r.passed for r in results), results
    assert list(outcome(results)) == ["shapes", "finite", "alone and in a group", "stop and resume"]


def trained(tmp_path, name: str, seeds: list[int], stop: int | None = None):
    """One group of `name` trained as check-agent trains it."""
    spec = registry.lookup(name)
    return conformance.train(tmp_path / ",".join(map(str, seeds)), name, conformance.TASK, seeds,
                             conformance.configuration(name, spec), stop)


def test_an_agent_that_leaves_out_a_part_fails_stop_and_resume_through_the_command_line(broken, monkeypatch,
                                                                                        capsys):
    assert cli_main(monkeypatch, "check-agent", "broken:Forgetful") == 1
    out = capsys.readouterr().out
    # The name its results go under, however it was typed.
    assert "check-agent broken.Forgetful on reacher-easy" in out and "of broken.Forgetful on reacher-easy" in out
    assert "broken:Forgetful" not in out
    rows = [" ".join(line.strip("│ ").split()) for line in out.splitlines() if "│" in line]
    assert [row.split(" │ ")[:2] for row in rows] == [["shapes", "pass"], ["finite", "pass"],
                                                           ["alone and in a group", "pass"],
                                                           ["stop and resume", "FAIL"]]
    # It resumes at step 50 with a fresh target critic: its first episode after that differs.
    assert rows[-1].startswith("stop and resume │ FAIL │ seed 0, train.parquet, step 75, episode 2, "), rows


def test_an_agent_with_noise_of_no_seed_fails_alone_and_in_a_group(broken, tmp_path):
    group, alone = trained(tmp_path, "broken:GlobalNoise", [0, 1]), trained(tmp_path, "broken:GlobalNoise", [1])
    result = conformance.same("alone and in a group", group, alone, [1], "in the group", "alone", 100)
    assert not result.passed
    # Its first 25 steps are uniform random actions, drawn from the seed's own stream: the same.
    assert result.detail.startswith("seed 1, evals.parquet, step 50, episode 0, "), result


def test_a_member_of_the_wrong_shape_is_named(broken):
    spec = registry.lookup("broken:FlatQ")
    result = conformance.shapes(spec, conformance.configuration("broken:FlatQ", spec), conformance.TASK)
    assert result == conformance.Result("shapes", False, "q_value(obs, action) gave shape [2, 1], not [2]")


def test_an_agent_whose_weights_turn_nan_fails_finite(broken, tmp_path):
    result = conformance.finite({"group": trained(tmp_path, "broken:Poisoned", [0, 1])})
    assert result == conformance.Result("finite", False, "seed 0: failed, diverged at step 26: non-finite actions")


@pytest.mark.parametrize("args, said", [
    (["nomodule:Agent"], "agent 'nomodule:Agent': cannot import nomodule"),
    (["sac", "--task", "walker-rn"], "unknown task 'walker-rn'; did you mean walker-run"),
    (["agents.sac:SAC"], "agent 'agents.sac:SAC' is the class of the built-in agents sac, sac-fixed: name one of them"),
    (["agents.td3.TD3"], "agent 'agents.td3.TD3' is the class of the built-in agent td3: name it"),
])
def test_a_name_that_does_not_resolve_is_one_line(monkeypatch, capsys, args, said):
    assert cli_main(monkeypatch, "check-agent", *args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"harness: error: {said}") and err.count("\n") == 1, err
