"""Rollout recordings, read back with Rerun's own RRD reader: scene, poses, camera, series, CLI."""

import io
import os
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np
import pytest
import rerun as rr
import torch
from PIL import Image
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from agents import AGENTS
from conftest import cli_main, harness_cmd
from harness import config, record, store
from harness.dmc import DmcEnv
from harness.env import Env
from harness.seeding import agent_streams

EPISODE = 30  # control steps per episode in the in-process recordings
EPISODES = 2
TINY_EPISODE = 100  # episode_steps of conftest's TINY_RUN, whose policies the CLI records


def read(path: Path) -> tuple[object, dict[str, list], dict[str, list]]:
    """(recording entry, entity -> chunks of the recording, entity -> chunks of the blueprint)."""
    reader = RrdReader(path)
    (entry,) = reader.recordings()
    chunks, views = defaultdict(list), defaultdict(list)
    for c in reader.stream().to_chunks():
        chunks[c.entity_path].append(c)
    for c in reader.stream(store=reader.blueprints()[0]).to_chunks():
        views[c.entity_path].append(c)
    return entry, chunks, views


def temporal(chunks: dict, entity: str, column: str) -> tuple[list[int], list]:
    """(steps, values) of a per-step column of an entity, ordered by step."""
    rows = []
    for c in chunks[entity]:
        batch = c.to_record_batch()
        if not c.is_static and column in batch.schema.names:
            rows += zip(batch.column("step").to_pylist(), batch.column(column).to_pylist())
    rows.sort(key=lambda r: r[0])
    return [s for s, _ in rows], [v for _, v in rows]


def static(chunks: dict, entity: str) -> dict:
    """Every static column of an entity, first row."""
    out = {}
    for c in chunks[entity]:
        if c.is_static:
            batch = c.to_record_batch()
            out.update({n: batch.column(n).to_pylist()[0] for n in batch.schema.names})
    return out


def blueprint_views(views: dict) -> set[tuple[str, str]]:
    out = set()
    for entity, cs in views.items():
        for c in cs:
            batch = c.to_record_batch()
            if "ViewBlueprint:class_identifier" in batch.schema.names:
                out.add((batch.column("ViewBlueprint:class_identifier")[0].as_py()[0],
                         batch.column("ViewBlueprint:space_origin")[0].as_py()[0]))
    return out


def small_agent(name: str, env: Env):
    cfg = {**config.defaults(name), "hidden": 32}
    return AGENTS[name].cls(*agent_streams([0]), env.obs_dim, env.act_dim, cfg, torch.device("cpu"))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Env, object]:
    """Two 30-step cartpole episodes of an untrained SAC agent, with whatever rendering this machine has."""
    env = DmcEnv("cartpole-swingup", 3, episode_steps=EPISODE)
    path = tmp_path_factory.mktemp("rec") / "sac.rrd"
    record.record_rollout(small_agent("sac", env), env, path, "harness-test", "sac/cartpole-swingup/seed=3/step=0",
                          episodes=EPISODES, name="sac")
    return path, env, record.rendering_error(env)


def test_ids_static_geoms_and_blueprint(recorded):
    path, env, rendering = recorded
    entry, chunks, views = read(path)
    assert (entry.application_id, entry.recording_id) == ("harness-test", "sac/cartpole-swingup/seed=3/step=0")
    assert "Boxes3D:half_sizes" in static(chunks, "/sac/scene/cart/cart")
    assert "Capsules3D:radii" in static(chunks, "/sac/scene/pole_1/pole_1")
    assert "Mesh3D:vertex_positions" in static(chunks, "/sac/scene/world/floor")
    shape_keys = (":half_sizes", ":radii", ":vertex_positions")
    shapes = [e for e in chunks if any(k.endswith(shape_keys) for k in static(chunks, e))]
    assert len(shapes) == len(record.visible_geoms(env.physics.model.ptr)) == 5
    got = blueprint_views(views)
    assert {("3D", "/sac/scene"), ("TimeSeries", "/")} <= got
    assert (("2D", "/sac/camera") in got) == (rendering is None)


def test_per_step_series_and_timelines(recorded):
    path, env, _ = recorded
    _, chunks, _ = read(path)
    stride = EPISODE + 1  # episode k starts at step k * (episode_steps + 1)
    states = [k * stride + t for k in range(EPISODES) for t in range(EPISODE + 1)]
    acted = [k * stride + t for k in range(EPISODES) for t in range(EPISODE)]
    rewarded = [s + 1 for s in acted]
    for body in ("cart", "pole_1"):
        assert temporal(chunks, f"/sac/scene/{body}", "Transform3D:translation")[0] == states
    for leaf in ("action", "q", "log_prob"):
        assert temporal(chunks, f"/sac/{leaf}", "Scalars:scalars")[0] == acted
    steps, rewards = temporal(chunks, "/sac/reward", "Scalars:scalars")
    assert steps == rewarded and len(rewards) == EPISODES * EPISODE
    _, returns = temporal(chunks, "/sac/return", "Scalars:scalars")
    first = np.cumsum([r[0] for r in rewards[:EPISODE]])
    np.testing.assert_allclose([r[0] for r in returns[:EPISODE]], first)
    _, actions = temporal(chunks, "/sac/action", "Scalars:scalars")
    assert all(len(a) == env.act_dim and max(map(abs, a)) <= 1 for a in actions)
    assert static(chunks, "/sac/action")["SeriesLines:names"] == ["slide"]
    sim = [c for c in chunks["/sac/reward"] if not c.is_static][0].to_record_batch().column("sim_time").to_pylist()
    assert sim[0].total_seconds() == pytest.approx(env.dm.control_timestep())


def last_pose(chunks: dict, entity: str) -> tuple[np.ndarray, Rotation]:
    _, translations = temporal(chunks, entity, "Transform3D:translation")
    _, quaternions = temporal(chunks, entity, "Transform3D:quaternion")
    return np.array(translations[-1][0]), Rotation.from_quat(quaternions[-1][0])


def test_logged_poses_place_geoms_where_mujoco_has_them(recorded):
    """Body pose (last state) composed with the geom's pose in its body = MuJoCo's own geom pose."""
    path, env, _ = recorded
    _, chunks, _ = read(path)
    model, data = env.physics.model.ptr, env.physics.data.ptr  # the env is left in the final state
    for g in record.visible_geoms(model):
        body = model.geom_bodyid[g]
        entity = f"/sac/scene/{model.body(body).name}"
        pos, rot = (np.zeros(3), Rotation.identity()) if body == 0 else last_pose(chunks, entity)
        local_pos, local_rot = last_pose(chunks, f"{entity}/{model.geom(g).name}")
        np.testing.assert_allclose(pos + rot.apply(local_pos), data.geom_xpos[g], atol=1e-5)
        np.testing.assert_allclose((rot * local_rot).as_matrix(), data.geom_xmat[g].reshape(3, 3), atol=1e-5)


def test_targets_moved_between_episodes_are_where_each_episode_has_them(tmp_path, monkeypatch):
    """reacher places its target by moving a geom of the world body at every reset."""
    monkeypatch.setattr(record, "render", lambda env: np.zeros((record.FRAME_HEIGHT, record.FRAME_WIDTH, 3), np.uint8))
    env = DmcEnv("reacher-easy", 7, episode_steps=3)
    record.record_rollout(small_agent("td3", env), env, tmp_path / "r.rrd", "harness-test", "r", episodes=3, name="td3")
    _, chunks, _ = read(tmp_path / "r.rrd")
    steps, logged = temporal(chunks, "/td3/scene/world/target", "Transform3D:translation")
    replay = DmcEnv("reacher-easy", 7, episode_steps=3)
    expected = []
    for _ in range(3):
        replay.reset()
        expected.append(replay.physics.named.model.geom_pos["target"].copy())
    assert steps == [0, 4, 8]
    np.testing.assert_allclose([t[0] for t in logged], expected, atol=1e-6)
    assert len({tuple(np.round(e, 6)) for e in expected}) == 3


def test_camera_frames_decode(recorded):
    path, _, rendering = recorded
    if rendering is not None:
        pytest.skip(f"no OpenGL rendering on this machine: {rendering}")
    _, chunks, _ = read(path)
    steps, blobs = temporal(chunks, "/sac/camera", "EncodedImage:blob")
    _, media = temporal(chunks, "/sac/camera", "EncodedImage:media_type")
    states, _ = temporal(chunks, "/sac/scene/cart", "Transform3D:translation")
    assert steps[0] == 0 and set(steps) <= set(states) and len(steps) < len(states)
    assert {m[0] for m in media} == {"image/jpeg"}
    image = Image.open(io.BytesIO(bytes(blobs[0][0])))
    assert image.format == "JPEG" and np.asarray(image).shape == (record.FRAME_HEIGHT, record.FRAME_WIDTH, 3)


def test_without_rendering_records_the_3d_scene_only(tmp_path, monkeypatch, capsys):
    def no_gl(env):
        raise RuntimeError("No OpenGL rendering backend is available.")

    monkeypatch.setattr(record, "render", no_gl)
    env = DmcEnv("cartpole-swingup", 0, episode_steps=10)
    summary = record.record_rollout(small_agent("td3", env), env, tmp_path / "td3.rrd", "harness-test", "td3",
                                    name="td3")
    warning = capsys.readouterr().err.strip()
    assert warning.startswith("harness: warning: no camera frames") and "\n" not in warning
    _, chunks, views = read(summary.path)
    assert summary.frames == 0 and "/td3/camera" not in chunks
    assert "/td3/log_prob" not in chunks  # TD3 has no log-probability
    assert "Boxes3D:half_sizes" in static(chunks, "/td3/scene/cart/cart")
    assert len(temporal(chunks, "/td3/q", "Scalars:scalars")[0]) == 10
    assert not any(kind == "2D" for kind, _ in blueprint_views(views))


@pytest.mark.parametrize("name", ["sac", "td3"])
def test_a_lane_of_a_group_agent_plays_as_its_saved_policy(name):
    """The training loop may record lane k of its S-seed agent: same as lane k cut out and loaded alone."""
    env = DmcEnv("cartpole-swingup", 0, episode_steps=10)
    cfg = {**config.defaults(name), "hidden": 32}
    group = AGENTS[name].cls(*agent_streams([4, 5]), env.obs_dim, env.act_dim, cfg, torch.device("cpu"))
    alone = AGENTS[name].cls(*agent_streams([5]), env.obs_dim, env.act_dim, cfg, torch.device("cpu"))
    alone.load_policy_state(group.policy_state(1))
    a = record.play(group, DmcEnv("cartpole-swingup", 0, episode_steps=10), name, 1, 11, False, lane=1, lanes=2)
    b = record.play(alone, DmcEnv("cartpole-swingup", 0, episode_steps=10), name, 1, 11, False)
    np.testing.assert_allclose(np.stack(a.actions), np.stack(b.actions), atol=1e-6)
    assert list(a.series) == list(b.series) == (["q", "log_prob"] if name == "sac" else ["q"])
    for series in a.series:
        np.testing.assert_allclose(a.series[series], b.series[series], atol=1e-5 if series == "q" else 1e-4)
    assert len(a.series["q"]) == 10


def test_height_field_is_a_mesh():
    model = DmcEnv("quadruped-escape", 0).physics.model.ptr
    (g,) = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_HFIELD]
    vertices, faces = record.heightfield(model, model.geom_dataid[g])
    nrow, ncol = model.hfield_nrow[0], model.hfield_ncol[0]
    assert vertices.shape == (nrow * ncol, 3) and faces.shape == (2 * (nrow - 1) * (ncol - 1), 3)
    assert g in record.visible_geoms(model) and isinstance(record.geom_shape(model, g), rr.Mesh3D)


@pytest.fixture(scope="module")
def suite_dir(tiny_run, tmp_path_factory) -> Path:
    """A copy of conftest's tiny run (sac and td3, policies saved at step 400), for these tests to
    record into."""
    out = tmp_path_factory.mktemp("results")
    shutil.copytree(tiny_run[0] / "smoke", out / "smoke")
    return out / "smoke"


def main(monkeypatch, *args: str) -> int:
    return cli_main(monkeypatch, "record", *args)


def test_cli_records_a_saved_policy(suite_dir, monkeypatch):
    assert main(monkeypatch, str(suite_dir), "--agent", "sac", "--task", "cartpole-swingup", "--seed", "0") == 0
    path = suite_dir / "runs" / "agent=sac" / "task=cartpole-swingup" / "seed=0" / "rollouts" / "step_400.rrd"
    entry, chunks, _ = read(path)
    assert (entry.application_id, entry.recording_id) == ("harness-smoke",
                                                          "sac/cartpole-swingup/seed=0/step=400/replay/episodes=1")
    assert len(temporal(chunks, "/sac/reward", "Scalars:scalars")[0]) == TINY_EPISODE
    assert len(temporal(chunks, "/sac/scene/pole_1", "Transform3D:quaternion")[0]) == TINY_EPISODE + 1
    assert "/sac/log_prob" in chunks


def test_a_recording_again_is_not_the_recording_scored_in_training(tiny_run, tmp_path, monkeypatch):
    # Rerun shows two files of one recording id as one recording: their episodes would interleave.
    scored = store.rollout_path(store.run_dir(tiny_run[0], "smoke", "sac", "cartpole-swingup", 0), 400)
    ids = {}
    for episodes in (1, 2):
        out = tmp_path / f"again_{episodes}.rrd"
        assert main(monkeypatch, str(tiny_run[0] / "smoke"), "--agent", "sac", "--task", "cartpole-swingup",
                    "--episodes", str(episodes), "--out", str(out)) == 0
        ids[episodes] = read(out)[0].recording_id
    assert read(scored)[0].recording_id == "sac/cartpole-swingup/seed=0/step=400"
    assert len({read(scored)[0].recording_id, *ids.values()}) == 3


def test_cli_3d_only_without_opengl(suite_dir, tmp_path):
    # A process of its own: mujoco and dm_control read MUJOCO_GL once, when first imported.
    out = tmp_path / "no_gl.rrd"
    result = subprocess.run(harness_cmd("record", str(suite_dir), "--agent", "td3", "--task", "cartpole-swingup",
                                        "--out", str(out)),
                            capture_output=True, text=True, env={**os.environ, "MUJOCO_GL": "disable"})
    assert result.returncode == 0, result.stderr
    assert [ln for ln in result.stderr.splitlines() if "warning" in ln] == [
        "harness: warning: no camera frames, recording the 3D scene only "
        "(RuntimeError: No OpenGL rendering backend is available.)"]
    _, chunks, _ = read(out)
    assert "/td3/camera" not in chunks and "Boxes3D:half_sizes" in static(chunks, "/td3/scene/cart/cart")
    assert len(temporal(chunks, "/td3/scene/cart", "Transform3D:translation")[0]) == TINY_EPISODE + 1


def test_cli_compare_from_the_same_initial_state(suite_dir, tmp_path, monkeypatch):
    out = tmp_path / "both.rrd"
    assert main(monkeypatch, str(suite_dir), "--task", "cartpole-swingup", "--compare", "--out", str(out)) == 0
    entry, chunks, views = read(out)
    assert entry.recording_id == "compare/cartpole-swingup/seed=0/sac=400,td3=400/episodes=1"
    first = [temporal(chunks, f"/{a}/scene/pole_1", "Transform3D:quaternion")[1][0] for a in ("sac", "td3")]
    assert first[0] == first[1]
    assert {("3D", "/sac/scene"), ("3D", "/td3/scene")} <= blueprint_views(views)
    assert "/sac/log_prob" in chunks and "/td3/log_prob" not in chunks


@pytest.mark.parametrize("args, message", [
    (["--agent", "nope"], "unknown agent 'nope'"),
    (["--agent", "sac", "--seed", "7"], "no run sac/cartpole-swingup/seed=7"),
    (["--agent", "sac", "--step", "x"], "--step must be 'latest' or a step number"),
    (["--agent", "sac", "--step", "200"], "no policy saved at step 200"),
    (["--agent", "sac", "--episodes", "0"], "--episodes must be positive"),
    (["--agent", "sac", "--compare"], "not both"),
    ([], "give --agent"),
])
def test_cli_bad_input_exits_2(suite_dir, monkeypatch, capsys, args, message):
    assert main(monkeypatch, str(suite_dir), "--task", "cartpole-swingup", *args) == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error:") and message in err and err.count("\n") == 1


def test_cli_no_saved_policy_or_runs_exits_2(suite_dir, tmp_path, monkeypatch, capsys):
    run = tmp_path / "smoke" / "runs" / "agent=sac" / "task=cartpole-swingup" / "seed=0"
    run.mkdir(parents=True)
    (run / "config.json").write_text((suite_dir / "runs" / "agent=sac" / "task=cartpole-swingup" / "seed=0" /
                                      "config.json").read_text())
    assert main(monkeypatch, str(tmp_path / "smoke"), "--agent", "sac", "--task", "cartpole-swingup") == 2
    assert "no saved policy under" in capsys.readouterr().err
    assert main(monkeypatch, str(tmp_path / "nowhere"), "--agent", "sac", "--task", "cartpole-swingup") == 2
    assert "no runs under" in capsys.readouterr().err


@pytest.mark.parametrize("agent", ["sac", "td3"])
def test_the_final_recording_is_a_scored_evaluation_episode(tmp_path, agent):
    """The .rrd written at the final evaluation is that evaluation's episode 0, not a new episode."""
    import pandas as pd

    from harness import suite
    from harness.loop import GroupSpec, train_group

    settings = {"steps": 300, "eval_every": 150, "eval_episodes": 3, "episode_steps": 50, "init_steps": 100,
                "batch_size": 16, "hidden": 16, "precision": "fp32"}
    cfg = suite.load("smoke").config(agent, "cartpole-swingup", settings)
    train_group(GroupSpec("smoke", agent, "cartpole-swingup", [0, 1], cfg, tmp_path), lambda p: None)
    for seed in (0, 1):
        run = tmp_path / "smoke" / "runs" / f"agent={agent}" / "task=cartpole-swingup" / f"seed={seed}"
        evals = pd.read_parquet(run / "evals.parquet").query("step == 300")
        _, chunks, _ = read(run / "rollouts" / "step_300.rrd")
        _, returns = temporal(chunks, f"/{agent}/return", "Scalars:scalars")
        _, rewards = temporal(chunks, f"/{agent}/reward", "Scalars:scalars")
        scored = evals.set_index("episode")["return"]
        assert len(rewards) == 50
        assert returns[-1][0] == pytest.approx(scored[0], abs=1e-9)
        assert all(returns[-1][0] != pytest.approx(scored[e], abs=1e-9) for e in (1, 2))  # episodes differ
        about = static(chunks, f"/{agent}/about")["TextDocument:text"][0]
        assert "recorded while it was scored" in about and repr(float(scored[0])) in about


def test_a_recording_of_a_saved_policy_says_its_episodes_are_fresh(suite_dir):
    run = suite_dir / "runs" / "agent=td3" / "task=cartpole-swingup" / "seed=0"
    summary = record.record_run(run, out=run / "fresh.rrd")
    _, chunks, _ = read(summary.path)
    assert "not episodes the run scored" in static(chunks, "/td3/about")["TextDocument:text"][0]


def test_a_saved_bf16_policy_plays_in_bf16_as_it_was_evaluated(tmp_path):
    import contextlib

    from harness import suite
    from harness.loop import GroupSpec, train_group

    settings = {"steps": 200, "eval_every": 200, "eval_episodes": 1, "episode_steps": 20, "init_steps": 100,
                "batch_size": 16, "hidden": 16, "precision": "bf16", "record": False}
    cfg = suite.load("smoke").config("sac", "cartpole-swingup", settings)
    train_group(GroupSpec("smoke", "sac", "cartpole-swingup", [0], cfg, tmp_path), lambda p: None)
    (agent, _, cast, _), _, _ = record.load_player(tmp_path / "smoke" / "runs" / "agent=sac" / "task=cartpole-swingup"
                                                / "seed=0", None)

    def actions(context) -> np.ndarray:
        with context:
            return np.stack(record.play(agent, DmcEnv("cartpole-swingup", 0, episode_steps=20), "sac", 1, 21, False).actions)

    in_bf16 = actions(torch.autocast("cpu", dtype=torch.bfloat16, cache_enabled=False))
    np.testing.assert_array_equal(actions(cast), in_bf16)
    assert not np.array_equal(actions(contextlib.nullcontext()), in_bf16)  # so the arithmetic is what differs
