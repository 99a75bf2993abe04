"""Gymnasium environments behind the environment interface: terminations and truncations kept
apart through the replay and the targets, actions on the environment's own bounds, episodes of
every length stored as they were played, recordings of the environment's own MuJoCo scene, and a
user's environment (docs/examples/my_envs.py) trained through the command line."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from rerun.chunk import RrdReader

from conftest import ROOT, cli_main
from harness import env as envs
from harness import groupstate, store, suite
from harness.errors import UserError
from harness.loop import GroupSpec, RunGroup, train_group
from harness.report.merge import read_runs
from harness.report.normalisation import normalisation

EXAMPLES = ROOT / "docs" / "examples"
TINY = {"hidden": 16, "batch_size": 16, "precision": "fp32", "value_episodes": 0, "record": False}


class Lengths(gym.Env):
    """Episodes of 1 to `longest` steps (drawn from np_random), each step paying 1: a return is its length."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def __init__(self, longest: int = 3) -> None:
        self.longest = longest

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.left = int(self.np_random.integers(1, self.longest + 1))
        return np.array([self.left / self.longest, self.np_random.uniform()], dtype=np.float32), {}

    def step(self, action):
        self.left -= 1
        obs = np.array([self.left / self.longest, float(action[0])], dtype=np.float32)
        return obs, 1.0, self.left == 0, False, {}


class Discrete(Lengths):
    action_space = gym.spaces.Discrete(2)


class Declared(Lengths):
    """Lengths that declares its return scale, as an environment of one's own may: 1 to `longest`."""

    return_scale = (1.0, 3.0)


gym.register(id="HarnessTestLengths-v0", entry_point=Lengths)
gym.register(id="HarnessTestLong-v0", entry_point=Lengths, kwargs={"longest": 40})
gym.register(id="HarnessTestDiscrete-v0", entry_point=Discrete)
gym.register(id="HarnessTestDeclared-v0", entry_point=Declared)


def config(task: str, **settings) -> dict:
    return suite.load("smoke").config("sac", task, {**TINY, **settings})


def test_terminal_states_do_not_bootstrap_and_truncations_do(tmp_path):
    # Hopper falls (terminates) within tens of random steps; a 40-step time limit truncates the
    # others. Every transition the replay gives back keeps the kind of end its step had, and the
    # critic's target is the bare reward for a terminal one and bootstraps for the rest.
    cfg = config("gym:Hopper-v5", steps=2000, eval_every=2000, episode_steps=40, init_steps=2000)
    group = RunGroup(GroupSpec("t", "sac", "gym:Hopper-v5", [0, 1], cfg, tmp_path), lambda p: None)
    steps: list[list] = [[], []]
    for k, env in enumerate(group.envs):
        real = env.step
        env.step = lambda action, k=k, real=real: steps[k].append(real(action)) or steps[k][-1]
    for _ in range(300):
        group.collect()
    kinds = {(st.terminal, st.truncated) for k in range(2) for st in steps[k]}
    assert {(True, False), (False, True), (False, False)} <= kinds
    batch = group.replay.gather(torch.arange(300).repeat(2, 1))
    target = group.agent.target(batch["reward"], batch["next_obs"], batch["not_done"])
    for k in range(2):
        terminal = torch.tensor([st.terminal for st in steps[k]])
        assert torch.equal(batch["not_done"][k] == 0, terminal)
        assert torch.equal(batch["reward"][k], torch.tensor([st.reward for st in steps[k]], dtype=torch.float32))
        assert torch.equal(target[k][terminal], batch["reward"][k][terminal])
        assert (target[k][~terminal] != batch["reward"][k][~terminal]).all()
        truncated = [i for i, st in enumerate(steps[k]) if st.truncated]
        for i in truncated:  # the state the time limit cut is the one its target bootstraps from
            assert torch.equal(batch["next_obs"][k, i], torch.from_numpy(steps[k][i].obs))


def test_actions_are_rescaled_onto_the_environments_bounds():
    env = envs.make("gym:Humanoid-v5", 0, "eval_env")
    assert np.allclose(env.low, -0.4) and np.allclose(env.high, 0.4)
    given = []
    real = env.gym.step
    env.gym.step = lambda a: given.append(a.copy()) or real(a)
    env.reset()
    for action in (np.ones(env.act_dim), -np.ones(env.act_dim), np.zeros(env.act_dim)):
        env.step(action)
    assert np.allclose(given, [[0.4] * env.act_dim, [-0.4] * env.act_dim, [0.0] * env.act_dim])


def test_return_scales_bound_dmc_returns_and_leave_gymnasiums_unbounded():
    assert envs.make("cartpole-swingup", 0, "eval_env", episode_steps=200).return_scale() == (0.0, 200.0)
    assert envs.make("gym:HalfCheetah-v5", 0, "eval_env").return_scale() is None


def test_seeded_from_our_streams_and_its_generator_state_round_trips():
    a, b = (envs.make("gym:Hopper-v5", 4, "eval_env") for _ in range(2))
    other = envs.make("gym:Hopper-v5", 4, "train_env")
    assert np.array_equal(a.reset(), b.reset()) and not np.array_equal(a.reset(), other.reset())
    state = a.rng_state()
    first = a.reset()
    a.set_rng_state(state)
    assert np.array_equal(a.reset(), first)


def test_episodes_of_every_length_are_evaluated_and_stored_as_played(tmp_path):
    # Episodes of 1 to 3 steps: a return is a length, and each seed's episodes follow one another,
    # so every training row's step is the sum of its lengths so far.
    task = "gym:HarnessTestLengths-v0"
    cfg = config(task, steps=300, eval_every=100, episode_steps=10, init_steps=50, eval_episodes=5)
    assert train_group(GroupSpec("lengths", "sac", task, [0, 1], cfg, tmp_path), lambda p: None)
    for seed in (0, 1):
        run = store.run_dir(tmp_path, "lengths", "sac", task, seed)
        train = pd.read_parquet(run / "train.parquet")
        assert (train["return"] == train["length"]).all()
        assert set(train["length"]) == {1, 2, 3}
        assert list(train["step"]) == list(np.cumsum(train["length"]))
        evals = pd.read_parquet(run / "evals.parquet")
        assert sorted(evals["step"].unique()) == [0, 100, 200, 300]
        assert set(evals["return"]) == {1.0, 2.0, 3.0}  # 1.0: an episode that ended at its first step
        expected = evals["return"].map({1.0: 1.0, 2.0: 1.99, 3.0: 1 + .99 + .99**2})
        assert np.allclose(evals["discounted_return"], expected, rtol=0, atol=1e-12)


def test_a_return_scale_the_environment_declares_is_recorded_and_normalises_its_task(tmp_path):
    # The report imports no environment: it reads the scale from config.json, and names it as the run's.
    task = "gym:HarnessTestDeclared-v0"
    cfg = config(task, steps=60, eval_every=60, episode_steps=10, init_steps=30, eval_episodes=2)
    assert train_group(GroupSpec("declared", "sac", task, [0], cfg, tmp_path), lambda p: None)
    meta = store.read_json(store.run_dir(tmp_path, "declared", "sac", task, 0) / "config.json")
    assert meta["return_scale"] == [1.0, 3.0]
    anchor = normalisation(read_runs(tmp_path / "declared")).anchors[task]
    assert (anchor.low, anchor.high) == (1.0, 3.0) and "declared by the run" in anchor.kind


def test_an_episode_that_ends_within_an_action_repeat_counts_the_steps_it_played(tmp_path):
    task = "gym:HarnessTestLengths-v0"
    cfg = config(task, steps=200, eval_every=200, episode_steps=10, init_steps=50, action_repeat=2)
    assert train_group(GroupSpec("repeat", "sac", task, [0], cfg, tmp_path), lambda p: None)
    train = pd.read_parquet(store.run_dir(tmp_path, "repeat", "sac", task, 0) / "train.parquet")
    assert (train["return"] == train["length"]).all() and set(train["length"]) == {1, 2, 3}


def test_seeds_out_of_step_checkpoint_where_due_and_resume_exactly(tmp_path, monkeypatch):
    # Episodes of 1 to 40 steps: the two seeds are seldom between episodes at the same step. The
    # first checkpoint comes within an episode of its step, and a run stopped there and resumed
    # ends as one that was never stopped.
    task = "gym:HarnessTestLong-v0"
    cfg = config(task, steps=400, eval_every=100, episode_steps=60, init_steps=50)
    saved = []
    save = groupstate.save
    monkeypatch.setattr(groupstate, "save", lambda group: saved.append(group.step) or save(group))
    stopped = GroupSpec("stopped", "sac", task, [0, 1], cfg, tmp_path)
    assert not train_group(stopped, lambda p: None, should_stop=lambda: bool(saved))
    assert 100 <= saved[0] <= 140
    assert train_group(stopped, lambda p: None)
    assert train_group(GroupSpec("whole", "sac", task, [0, 1], cfg, tmp_path), lambda p: None)
    for kind in ("evals", "train"):
        a, b = (store.load(tmp_path / name, kind).drop(columns=["wall_time_s", "steps_per_s"], errors="ignore")
                for name in ("stopped", "whole"))
        pd.testing.assert_frame_equal(a, b)


def test_the_replay_keeps_every_cut_episode_through_its_wraps(tmp_path):
    # Checkpoints every 10 steps cut episodes often; the replay of 60 transitions wraps many
    # times. Its last 60 transitions are each seed's last 60, as the environments played them.
    task = "gym:HarnessTestLong-v0"
    cfg = config(task, steps=600, eval_every=600, checkpoint_every=10, episode_steps=60, init_steps=600,
                 replay_size=60)
    group = RunGroup(GroupSpec("cuts", "sac", task, [0, 1], cfg, tmp_path), lambda p: None)
    played: list[list] = [[], []]  # (obs, reward, next_obs, not_done) per step, as the env played it
    for k, env in enumerate(group.envs):
        reset, step, now = env.reset, env.step, {}

        def reset_and_keep(reset=reset, now=now):
            now["obs"] = reset()
            return now["obs"]

        def step_and_keep(action, k=k, step=step, now=now):
            st = step(action)
            played[k].append((now["obs"], st.reward, st.obs, 0.0 if st.terminal else 1.0))
            now["obs"] = st.obs
            return st
        env.reset, env.step = reset_and_keep, step_and_keep
    assert group.train_loop(lambda: False)
    ends = len(group.files.rows["train"][0])
    assert ends > 600 / 40  # more episodes than the lengths alone make: the cuts
    slots = torch.tensor([i % 60 for i in range(540, 600)])
    batch = group.replay.gather(slots.repeat(2, 1))
    for k in range(2):
        for j, (obs, reward, next_obs, not_done) in enumerate(played[k][540:]):
            assert np.array_equal(batch["obs"][k, j].numpy(), obs)
            assert batch["reward"][k, j] == reward and batch["not_done"][k, j] == not_done
            if not_done:
                assert np.array_equal(batch["next_obs"][k, j].numpy(), next_obs)


def test_bad_environments_are_one_line(capsys, monkeypatch, tmp_path):
    for task, said in (("gym:HalfCheetah-v9", "unknown Gymnasium environment 'HalfCheetah-v9'"),
                       ("gym:HarnessTestDiscrete-v0", "not a Box"),
                       ("gym:CarRacing-v3", "cannot be made here"),
                       ("gym:no_such_module:X-v0", "cannot import no_such_module")):
        with pytest.raises(UserError, match=said):
            envs.check_task(task)
        code = cli_main(monkeypatch, "run", "--suite", "smoke", "--tasks", task, "--dry-run", "--out", str(tmp_path))
        err = capsys.readouterr().err
        assert code == 2 and err.startswith("harness: error:") and said in err and len(err.strip().splitlines()) == 1


def test_a_misspelled_gym_task_is_said_as_one_before_anything_is_made(capsys, monkeypatch, tmp_path):
    """An empty module or id, or a ':' more, is a spelling mistake: gymnasium.make would import an empty module."""
    monkeypatch.setattr(gym, "make", lambda *args, **kwargs: pytest.fail("made"))
    for task in ("gym::Hopper-v5", "gym:", "gym:my_envs:", "gym:my_envs:Cliff-v0:Hopper-v5"):
        code = cli_main(monkeypatch, "run", "--suite", "smoke", "--tasks", task, "--dry-run", "--out", str(tmp_path))
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1
        assert err.startswith(f"harness: error: task {task!r} is misspelled: a Gymnasium task is gym:ID or "
                              "gym:MODULE:ID")


def test_one_of_gymnasiums_own_environments_has_one_name_without_a_module(capsys, monkeypatch, tmp_path):
    """gym:os:Hopper-v5 would make Hopper-v5 (any module imports, then the id is made) under a folder of
    its own, beside gym:Hopper-v5's."""
    for task in ("gym:os:Hopper-v5", "gym:gymnasium:Hopper-v5"):
        code = cli_main(monkeypatch, "run", "--suite", "smoke", "--tasks", task, "--dry-run", "--out", str(tmp_path))
        err = capsys.readouterr().err
        assert code == 2 and err == (f"harness: error: task {task!r}: Hopper-v5 is one of Gymnasium's own "
                                     "environments, which need no module: name it gym:Hopper-v5\n")


def test_an_unknown_gym_id_lists_what_is_registered_and_says_only_continuous_actions_are_taken(monkeypatch):
    """Which registered environments act continuously shows only once each is made: the list is not
    called valid, and holds no id with a namespace, which the harness refuses."""
    monkeypatch.setitem(gym.registry, "harnesstest/Lengths-v0", gym.spec("HarnessTestLengths-v0"))
    with pytest.raises(UserError) as refused:
        envs.check_task("gym:harnesstest-Lengths-v0")
    said = str(refused.value)
    assert "; did you mean " in said and " registered: " in said and "valid" not in said
    assert "harnesstest/" not in said and said.endswith("; the harness takes only those with continuous (Box) actions")


@pytest.fixture(scope="module")
def cliff(tmp_path_factory):
    """docs/environments.md's example: sac on the user's Cliff-v0 by `harness run`, in its module's folder."""
    out = tmp_path_factory.mktemp("cliff")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(EXAMPLES)
        code = cli_main(mp, "run", "--suite", "smoke", "--agents", "sac", "--tasks", "gym:my_envs:Cliff-v0",
                        "--seeds", "2", "--steps", "400", "--set", "eval_every=200", "--set", "init_steps=100",
                        "--set", "episode_steps=50", "--set", "hidden=16", "--workers", "1", "--out", str(out))
    assert code == 0
    return out / "smoke"


def test_the_doc_shows_the_example_that_is_tested():
    assert f"```python\n{(EXAMPLES / 'my_envs.py').read_text()}```" in (ROOT / "docs" / "environments.md").read_text()


def test_a_users_own_environment_trains_through_the_command_line(cliff):
    evals = store.load(cliff)
    assert set(evals["task"]) == {"gym:my_envs:Cliff-v0"} and sorted(evals["step"].unique()) == [0, 200, 400]
    train = store.load(cliff, "train")
    assert (train["return"] == train["length"]).all() and train["length"].min() >= 1
    for seed in (0, 1):
        assert store.read_json(store.run_in(cliff, "sac", "gym:my_envs:Cliff-v0", seed) / "status.json")["state"] == "done"


def test_a_users_own_environment_exports_its_policies_only_with_its_module_named(cliff, tmp_path, monkeypatch,
                                                                                capsys):
    monkeypatch.chdir(EXAMPLES)
    assert cli_main(monkeypatch, "export", str(cliff), str(tmp_path / "without")) == 0
    assert "with 0 final policies" in " ".join(capsys.readouterr().out.split())
    assert cli_main(monkeypatch, "export", str(cliff), str(tmp_path / "with"), "--env-code", "my_envs") == 0
    assert "with 2 final policies" in " ".join(capsys.readouterr().out.split())


def test_a_recording_shows_the_environments_own_mujoco_scene(tmp_path):
    task = "gym:Hopper-v5"
    cfg = config(task, steps=60, eval_every=60, episode_steps=30, init_steps=30, eval_episodes=1, record=True)
    assert train_group(GroupSpec("rec", "sac", task, [0], cfg, tmp_path), lambda p: None)
    path = store.rollout_path(store.run_dir(tmp_path, "rec", "sac", task, 0), 60)
    entities = {c.entity_path for c in RrdReader(path).stream().to_chunks()}
    model = gym.make("Hopper-v5").unwrapped.model
    for body in ("torso", "thigh", "leg", "foot"):
        assert model.body(body).id > 0 and f"/sac/scene/{body}" in entities
    assert "/sac/camera" in entities and "/sac/return" in entities
    subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(path)], check=True,
                   capture_output=True)
