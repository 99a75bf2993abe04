"""The agent registry: suite files and the command line name agents by these keys."""

from dataclasses import dataclass

from agents import ddpg, sac, td3
from agents.params import Param, defaults, with_defaults


@dataclass(frozen=True)
class AgentSpec:
    """A named agent: its class, its hyperparameters (defaults and bounds), what it is, and the colour
    a report draws it in: the same in every report. An agent from outside `agents/` has none, since a
    report imports no agent code; it takes a spare colour."""

    cls: type
    params: dict[str, Param]
    description: str
    color: str | None = None

    @property
    def defaults(self) -> dict:
        return defaults(self.params)


# In this order in a report's tables and figures, before any other agent.
AGENTS: dict[str, AgentSpec] = {
    "sac": AgentSpec(sac.SAC, sac.PARAMS,
                     "SAC, temperature learned toward entropy -dim(A) (Haarnoja et al. 2018b)", "tab:blue"),
    "sac-fixed": AgentSpec(sac.SAC,
                           with_defaults(sac.PARAMS, "Haarnoja et al. 2018a: reward scale 5, alpha = 1/5; SpinningUp",
                                         alpha=0.2, learn_alpha=False),
                           "SAC, fixed temperature alpha = 0.2 (Haarnoja et al. 2018a)", "tab:purple"),
    "td3": AgentSpec(td3.TD3, td3.PARAMS, "TD3 (Fujimoto et al. 2018)", "tab:orange"),
    "ddpg": AgentSpec(ddpg.DDPG, ddpg.PARAMS, "DDPG as re-tuned in the TD3 paper, 'OurDDPG' (Fujimoto et al. 2018)",
                      "tab:green"),
}
