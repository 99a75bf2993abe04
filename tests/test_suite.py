import pytest

from harness import suite
from harness.config import config_hash, parse_value
from harness.errors import UserError


def write(tmp_path, text: str):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


BASE = 'agents = ["sac", "td3"]\ntasks = ["cartpole-swingup", "walker-run"]\n'


def test_dmc5_schedules_all_four_agents_on_five_tasks():
    s = suite.load("dmc5")
    assert s.agents == ["sac", "sac-fixed", "td3", "ddpg"]
    assert s.tasks == ["cartpole-swingup", "reacher-hard", "cheetah-run", "walker-run", "humanoid-walk"]
    assert s.config("sac", "walker-run")["steps"] == 1_000_000
    assert s.config("td3", "humanoid-walk")["steps"] == 3_000_000
    assert s.config("sac-fixed", "walker-run")["alpha"] == 0.2
    assert s.config("sac", "walker-run")["learn_alpha"] is True


def test_mujoco5_schedules_all_four_agents_on_gymnasiums_five_locomotion_tasks():
    s = suite.load("mujoco5")
    assert s.agents == ["sac", "sac-fixed", "td3", "ddpg"]
    assert s.tasks == ["gym:HalfCheetah-v5", "gym:Hopper-v5", "gym:Walker2d-v5", "gym:Ant-v5", "gym:Humanoid-v5"]
    cfg = s.config("td3", "gym:Humanoid-v5")
    assert (cfg["steps"], cfg["eval_every"], cfg["eval_episodes"], cfg["episode_steps"]) == (1_000_000, 5000, 10, 1000)


def test_a_gymnasium_task_a_suite_names_is_checked_as_it_loads(tmp_path):
    with pytest.raises(UserError, match="unknown Gymnasium environment 'Hopper-v9'; did you mean Hopper-v5"):
        suite.load(write(tmp_path, 'agents = ["sac"]\ntasks = ["gym:Hopper-v9"]\n'))


@pytest.mark.parametrize("text, said", [
    ('agents = ["sac"]\ntasks = ["gym:Hoper-v5"]\n', "s.toml: task 'gym:Hoper-v5': unknown Gymnasium environment"),
    ('agents = ["sac"]\ntasks = ["gym::Hopper-v5"]\n', "s.toml: task 'gym::Hopper-v5' is misspelled"),
    ('agents = ["sac"]\ntasks = ["walker-rn"]\n', "s.toml: unknown task 'walker-rn'"),
    (BASE + "[task.walker-rn]\nsteps = 1\n", "s.toml [task]: unknown task 'walker-rn'"),
    ('agents = ["sca"]\ntasks = ["walker-run"]\n', "unknown agent in s.toml: 'sca'"),
])
def test_a_misspelled_entry_of_a_suite_file_names_the_file_and_the_entry(tmp_path, text, said):
    with pytest.raises(UserError) as e:
        suite.load(write(tmp_path, text))
    assert str(e.value).startswith(said)


def test_layers_apply_in_order(tmp_path):
    s = suite.load(write(tmp_path, BASE + """
[settings]
steps = 100
lr = 1e-3
[task.walker-run]
steps = 200
[agent.td3]
steps = 300
[agent.td3.task.walker-run]
steps = 400
"""))
    assert s.config("sac", "cartpole-swingup")["steps"] == 100
    assert s.config("sac", "walker-run")["steps"] == 200
    assert s.config("td3", "cartpole-swingup")["steps"] == 300
    assert s.config("td3", "walker-run")["steps"] == 400
    assert s.config("td3", "walker-run", {"steps": 500})["steps"] == 500
    assert s.config("sac", "walker-run")["lr"] == 1e-3


@pytest.mark.parametrize("text, message", [
    ("agents = [", "not valid TOML"),
    (BASE + "[settings]\nlrr = 1\n", "did you mean lr"),
    (BASE + "[settings]\nsteps = 'many'\n", "steps must be int"),
    (BASE + "[settings]\nsteps = 0\n", r"steps must be in \[1, 100,000,000\], got 0"),
    (BASE + "[settings]\nsteps = -5\n", r"steps must be in \[1, 100,000,000\]"),
    (BASE + "[settings]\nsteps = 1_000_000_000_000\n", r"steps must be in \[1, 100,000,000\]"),
    (BASE + "[settings]\ngamma = 2\n", r"gamma must be in \[0, 1\), got 2.0"),
    (BASE + "[settings]\ngamma = 1\n", r"gamma must be in \[0, 1\)"),
    (BASE + "[settings]\nlr = inf\n", r"lr must be in \(0, 1\], got inf"),
    (BASE + "[settings]\nlr = nan\n", r"lr must be in \(0, 1\], got nan"),
    (BASE + "[settings]\ntau = -1\n", r"tau must be in \(0, 1\]"),
    (BASE + "[settings]\nbatch_size = 0\n", r"batch_size must be in \[1, 65,536\]"),
    (BASE + "[settings]\nreplay_size = 1e12\n", "replay_size must be int"),
    (BASE + "[settings]\nreplay_size = 1_000_000_000\n", r"replay_size must be in \[1, 10,000,000\]"),
    (BASE + "[agent.sac]\nalpha = nan\n", r"alpha must be in \(0, 10000\], got nan"),
    (BASE + "[agent.sac]\nlog_std_min = 3.0\n", r"log_std_min \(3\) must be below log_std_max \(2\)"),
    (BASE + "[agent.td3]\npolicy_delay = 0\n", r"policy_delay must be in \[1, 1,000\]"),
    ('agents = ["sac", "sac"]\ntasks = ["walker-run"]\n', "names sac more than once"),
    ('agents = ["sac"]\ntasks = ["walker-run", "walker-run"]\n', "names walker-run more than once"),
    (BASE + "[agent]\nsac = 3\n", r"\[agent.sac\] must be a table"),
    (BASE + "[task]\nwalker-run = 3\n", r"\[task.walker-run\] must be a table"),
    (BASE + "settings = 3\n", r"\[settings\] must be a table"),
    (BASE + "[agent.sac]\ntask = 1\n", r"\[agent.sac.task\] must be a table"),
    (BASE + "[agent.sac.task]\nwalker-run = 1\n", r"\[agent.sac.task.walker-run\] must be a table"),
    (BASE + "[settings]\nprecision = 'fp16'\n", "precision must be one of auto, fp32, bf16"),
    (BASE + "seeds = 0\n", r"seeds must be an integer in 1..1000"),
    (BASE + "seeds = 100000000\n", r"seeds must be an integer in 1..1000"),
    ('agents = ["sac"]\ntasks = ["walker-rn"]\n', "did you mean walker-run"),
    ('agents = ["sack"]\ntasks = ["walker-run"]\n', "did you mean sac"),
    (BASE + "[task.cartpole-swingupp]\nsteps = 1\n", "unknown task"),
    (BASE + "[agent.sac.task.nope-nope]\nsteps = 1\n", "unknown task"),
    (BASE + "taks = []\n", "did you mean tasks"),
    ('agents = []\ntasks = ["walker-run"]\n', "non-empty list"),
    (BASE + "[settings]\nsteps = 1001\naction_repeat = 2\n", "multiple of action_repeat"),
])
def test_bad_suites_are_one_line_errors(tmp_path, text, message):
    with pytest.raises(UserError, match=message) as e:
        suite.load(write(tmp_path, text))
    assert "\n" not in str(e.value)


def test_unknown_suite_name():
    with pytest.raises(UserError, match="did you mean smoke"):
        suite.load("smok")


def test_a_folder_named_like_a_suite_does_not_hide_it(tmp_path, monkeypatch):
    (tmp_path / "smoke").mkdir()  # as in results/, where each suite has its folder
    monkeypatch.chdir(tmp_path)
    assert suite.load("smoke").name == "smoke"


def test_any_dmc_task_is_valid(tmp_path):
    s = suite.load(write(tmp_path, 'agents = ["sac"]\ntasks = ["ball_in_cup-catch", "humanoid_CMU-run"]\n'))
    assert s.tasks == ["ball_in_cup-catch", "humanoid_CMU-run"]


def test_command_line_values_parse_as_toml():
    assert parse_value("3") == 3 and parse_value("1e-4") == 1e-4
    assert parse_value("true") is True and parse_value("bf16") == "bf16"


def test_config_hash_changes_with_any_value():
    s = suite.load("smoke")
    a, b = s.config("sac", "cartpole-swingup"), s.config("sac", "cartpole-swingup", {"lr": 1e-3})
    assert config_hash(a) == config_hash(dict(a)) != config_hash(b)
