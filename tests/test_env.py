import numpy as np
import pytest
from dm_env import StepType

from harness.dmc import DmcEnv, split_task
from harness.errors import UserError


def test_observations_are_flat_float32_with_scalar_entries_included():
    env = DmcEnv("walker-run", 0)
    obs = env.reset()
    # walker: orientations (14) + height (a 0-d entry) + velocity (9)
    assert env.keys == ["orientations", "height", "velocity"]
    assert obs.dtype == np.float32 and obs.shape == (24,) == (env.obs_dim,)
    assert obs[14] == pytest.approx(env.physics.torso_height())


def test_time_limit_is_a_truncation_not_a_terminal_state():
    env = DmcEnv("cartpole-swingup", 0, episode_steps=10)
    env.reset()
    steps = [env.step(np.zeros(1)) for _ in range(10)]
    assert not any(s.last for s in steps[:-1])
    assert steps[-1].truncated and not steps[-1].terminal and steps[-1].last


def test_an_episode_dm_control_ends_with_a_discount_is_a_truncation():
    # The tasks run without dm_control's own time limit, but an episode it ends anyway is over (it
    # resets on the next step): a last step with discount 0 is terminal, with any other truncated.
    env = DmcEnv("cartpole-swingup", 0, episode_steps=10)
    env.reset()
    real = env.dm.step
    for discount, terminal in ((1.0, False), (0.0, True)):
        env.dm.step = lambda a, d=discount: real(a)._replace(step_type=StepType.LAST, discount=d)
        st = env.step(np.zeros(1))
        assert st.last and st.terminal == terminal and st.truncated == (not terminal)


def test_actions_outside_the_unit_box_are_rejected():
    env = DmcEnv("cartpole-swingup", 0)
    env.reset()
    with pytest.raises(ValueError, match=r"within \[-1, 1\]"):
        env.step(np.array([1.5]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))


def test_action_repeat_sums_rewards_and_counts_control_steps():
    one, two = DmcEnv("cartpole-balance", 3, episode_steps=20), DmcEnv("cartpole-balance", 3, episode_steps=20, action_repeat=2)
    one.reset(), two.reset()
    a = np.array([0.3])
    r1 = one.step(a).reward + one.step(a).reward
    s2 = two.step(a)
    assert s2.reward == pytest.approx(r1)
    assert two.t == 2
    agent_steps = 1
    while not two.step(a).last:
        agent_steps += 1
    assert agent_steps + 1 == 10 and two.t == 20  # 20 control steps are 10 agent steps


def test_same_seed_same_episode_and_rng_state_round_trip():
    a, b = DmcEnv("reacher-hard", 7), DmcEnv("reacher-hard", 7)
    assert np.array_equal(a.reset(), b.reset())
    state = a.rng_state()
    first = a.reset()
    a.set_rng_state(state)
    assert np.array_equal(a.reset(), first)


def test_task_names():
    assert split_task("ball_in_cup-catch") == ("ball_in_cup", "catch")
    with pytest.raises(UserError, match="did you mean cheetah-run"):
        split_task("cheetah-rn")
