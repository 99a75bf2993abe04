"""Rollout recordings as Rerun `.rrd` files: the MuJoCo scene in 3D, camera frames and per-step series.

Entities of one agent, under a prefix that is the agent's name (so agents compare side by side):

    <agent>/scene/<body>              Transform3D per state: the body's pose in the world
    <agent>/scene/<body>/<geom>       the geom's shape (static) and its pose in the body, per episode
                                      (tasks move targets between episodes by moving geoms)
    <agent>/camera                    JPEG frames of the task's camera 0, at about CAMERA_FPS
    <agent>/action                    Scalars, one per actuator, at the step the action is taken
    <agent>/q                         the critic's Q(s, a) of the action taken
    <agent>/<series>                  the agent's own per-step series (`explain`: SAC's log_prob)
    <agent>/reward, <agent>/return    Scalars at the step the reward arrives (one row per step)

Timelines: `step` counts control steps from the recording's start (episode k starts at step
k * (episode_steps + 1), so that every state has its own step), `sim_time` is step times the
control timestep. Both come from the environment interface (`Env.mujoco`, `Env.render`): the 3D
scene needs no OpenGL; camera frames are left out where rendering fails.
"""

import contextlib
import functools
import sys
import time
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import torch
from PIL import Image

from agents import AgentSpec
from agents.protocol import Agent
from harness import gl, policy, precision, store
from harness.env import Env, check_task, make
from harness.errors import UserError, unknown

gl.import_suite()  # chooses MUJOCO_GL, which mujoco reads when first imported
import mujoco  # noqa: E402

FRAME_HEIGHT, FRAME_WIDTH = 240, 320
JPEG_QUALITY = 70
CAMERA_FPS = 20.0  # of simulated time; the 3D scene is logged at every step
DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)  # MuJoCo's: a material then decides
PLANE_HALF_SIZE = 10.0  # metres, for planes that MuJoCo draws as infinite (size 0)
VISIBLE_GROUPS = 3  # MuJoCo's default rendering shows geom groups 0, 1 and 2
DRAWN = {int(t) for t in (  # all geom types but SDF and flex
    mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD, mujoco.mjtGeom.mjGEOM_SPHERE,
    mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_ELLIPSOID, mujoco.mjtGeom.mjGEOM_CYLINDER,
    mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_MESH)}


@dataclass
class Rollout:
    """One agent's episodes, kept in memory so the recording is written in one go afterwards."""

    name: str
    about: str = ""  # what these episodes are: scored ones of an evaluation, or fresh ones
    episode_steps: list[int] = field(default_factory=list)       # the step each episode starts at
    geom_positions: list[np.ndarray] = field(default_factory=list)    # [geoms, 3] per episode
    geom_quaternions: list[np.ndarray] = field(default_factory=list)  # [geoms, 4], xyzw, per episode
    state_steps: list[int] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)    # [bodies, 3] per state
    quaternions: list[np.ndarray] = field(default_factory=list)  # [bodies, 4], xyzw, per state
    action_steps: list[int] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    series: dict[str, list[float]] = field(default_factory=dict)  # "q" and the agent's `explain`, per action
    reward_steps: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    frame_steps: list[int] = field(default_factory=list)
    frames: list[bytes] = field(default_factory=list)


@dataclass
class Summary:
    """What a recording holds, for the command line's one-line report."""

    path: Path
    steps: int
    frames: int
    seconds: float


def entity_name(kind: str, name: str, index: int) -> str:
    return rr.escape_entity_path_part(name or f"{kind}_{index}")


def body_path(model: mujoco.MjModel, prefix: str, body: int) -> str:
    return f"{prefix}/scene/{entity_name('body', model.body(body).name, body)}"


def geom_path(model: mujoco.MjModel, prefix: str, g: int) -> str:
    return f"{body_path(model, prefix, model.geom_bodyid[g])}/{entity_name('geom', model.geom(g).name, g)}"


def geom_color(model: mujoco.MjModel, g: int) -> np.ndarray:
    """RGBA in [0, 1]: the geom's own colour if set, else its material's (times its texture's mean)."""
    rgba = model.geom_rgba[g].copy()
    mat = model.geom_matid[g]
    if mat < 0 or not np.allclose(rgba, DEFAULT_RGBA):
        return rgba
    rgba = model.mat_rgba[mat].copy()
    tex = model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB]
    if tex >= 0:
        n = model.tex_height[tex] * model.tex_width[tex] * model.tex_nchannel[tex]
        texels = model.tex_data[model.tex_adr[tex]:model.tex_adr[tex] + n].reshape(-1, model.tex_nchannel[tex])
        rgba[:3] *= texels[:, :3].mean(0) / 255.0
    return rgba


def triangle_mesh(vertices: np.ndarray, faces: np.ndarray, rgba: np.ndarray) -> rr.Mesh3D:
    """A Mesh3D with per-vertex normals averaged from its faces, for smooth shading."""
    corners = vertices[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_normals)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, vertex_normals=normals, albedo_factor=rgba)


def heightfield(model: mujoco.MjModel, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of a height field: data in [0, 1] scaled by its elevation size[2]."""
    nrow, ncol = model.hfield_nrow[h], model.hfield_ncol[h]
    rx, ry, top, _ = model.hfield_size[h]
    adr = model.hfield_adr[h]
    z = model.hfield_data[adr:adr + nrow * ncol].reshape(nrow, ncol) * top
    x, y = np.meshgrid(np.linspace(-rx, rx, ncol), np.linspace(-ry, ry, nrow))
    vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    i = np.arange(nrow * ncol).reshape(nrow, ncol)
    a, b, c, d = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return vertices, faces


def geom_shape(model: mujoco.MjModel, g: int) -> rr.AsComponents:
    """The geom as a Rerun shape in its own frame."""
    kind, size, rgba = model.geom_type[g], model.geom_size[g], geom_color(model, g)
    solid = rr.components.FillMode.Solid
    if kind == mujoco.mjtGeom.mjGEOM_PLANE:
        hx, hy = (s if s > 0 else PLANE_HALF_SIZE for s in size[:2])
        vertices = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], dtype=np.float64)
        return triangle_mesh(vertices, np.array([[0, 1, 2], [0, 2, 3]]), rgba)
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[rgba], fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size], colors=[rgba], fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        # Rerun's capsule runs from its translation along +z; MuJoCo's is centred on the origin.
        return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]],
                             colors=[rgba], fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[rgba], fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size], colors=[rgba], fill_mode=solid)
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        m = model.geom_dataid[g]
        vertices = model.mesh_vert[model.mesh_vertadr[m]:model.mesh_vertadr[m] + model.mesh_vertnum[m]]
        faces = model.mesh_face[model.mesh_faceadr[m]:model.mesh_faceadr[m] + model.mesh_facenum[m]]
        return triangle_mesh(vertices.astype(np.float64), faces, rgba)
    if kind == mujoco.mjtGeom.mjGEOM_HFIELD:
        return triangle_mesh(*heightfield(model, model.geom_dataid[g]), rgba)
    raise ValueError(f"geom {g} of type {kind} is not drawn")


def visible_geoms(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom_type[g] in DRAWN
            and model.geom_group[g] < VISIBLE_GROUPS and geom_color(model, g)[3] > 0]


def moving_bodies(model: mujoco.MjModel) -> list[int]:
    """Bodies with something to draw, other than the world body, whose poses are logged per state."""
    return sorted({int(model.geom_bodyid[g]) for g in visible_geoms(model)} - {0})


def log_scene(rec: rr.RecordingStream, model: mujoco.MjModel, prefix: str) -> None:
    """Every visible geom's shape once, static, as a child of its body's entity (z is up in MuJoCo)."""
    rec.log(f"{prefix}/scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for g in visible_geoms(model):
        rec.log(geom_path(model, prefix, g), geom_shape(model, g), static=True)


def render(env: Env) -> np.ndarray:
    return env.render(FRAME_HEIGHT, FRAME_WIDTH)


def simulation(env: Env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The env's MuJoCo model and data, or a UserError where it has none to show."""
    sim = env.mujoco()
    if sim is None:
        raise UserError(f"{env.task} has no MuJoCo model and data: a recording shows a MuJoCo scene")
    return sim


def jpeg(frame: np.ndarray) -> bytes:
    buf = BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def rendering_error(env: Env) -> str | None:
    """Why camera frames cannot be rendered here (no or broken OpenGL), or None when they can."""
    try:
        render(env)
    except Exception as e:  # the backends raise RuntimeError, mujoco.FatalError or GL errors
        return f"{type(e).__name__}: {e}".splitlines()[0]
    return None


@torch.no_grad()
def explain(agent: Agent, obs: torch.Tensor, action: torch.Tensor) -> dict[str, np.ndarray]:
    """Per lane, the series a recording shows of evaluation actions: the critic's Q and the agent's own."""
    series = {"q": agent.q_value(obs, action), **agent.explain(obs, action)}
    return {name: values.float().cpu().numpy() for name, values in series.items()}


def _guarded(method):
    """Run a capture step unless an earlier one failed; keep a failure in `error` instead of raising it."""
    @functools.wraps(method)
    def run(self, *args) -> None:
        if self.error is None:
            try:
                method(self, *args)
            except Exception as e:
                self.error = f"{type(e).__name__}: {e}".splitlines()[0]
    return run


class Capture:
    """Keeps what a recording shows of one environment's episodes while they are played: by `play`
    below, or by the training loop's evaluation, whose recording is then a scored episode.

    Call `begin` right after `env.reset()`, `act` before each `env.step` and `stepped` after it.
    An error while capturing (a render that fails) is kept in `error` and ends the capture,
    never the episode being played.
    """

    def __init__(self, env: Env, name: str, stride: int, camera: bool) -> None:
        self.env, self.stride, self.camera = env, stride, camera
        self.error: str | None = None
        model = simulation(env)[0]
        self.bodies, self.geoms = moving_bodies(model), visible_geoms(model)
        self.frame_every = max(1, round(1.0 / (CAMERA_FPS * env.control_timestep * env.action_repeat)))
        self.rollout = Rollout(name)
        self.start, self.decisions, self.total = 0, 0, 0.0

    def _keep_state(self, step: int) -> None:
        out, data = self.rollout, simulation(self.env)[1]
        out.state_steps.append(step)
        out.positions.append(data.xpos[self.bodies])  # indexing with a list copies
        out.quaternions.append(data.xquat[self.bodies][:, [1, 2, 3, 0]])
        if self.camera and self.decisions % self.frame_every == 0:
            out.frame_steps.append(step)
            out.frames.append(jpeg(render(self.env)))

    @_guarded
    def begin(self) -> None:
        out, model = self.rollout, simulation(self.env)[0]
        self.start, self.decisions, self.total = len(out.episode_steps) * self.stride, 0, 0.0
        out.episode_steps.append(self.start)
        out.geom_positions.append(model.geom_pos[self.geoms])
        out.geom_quaternions.append(model.geom_quat[self.geoms][:, [1, 2, 3, 0]])
        self._keep_state(self.start)

    @_guarded
    def act(self, action: np.ndarray, series: dict[str, float]) -> None:
        out = self.rollout
        out.action_steps.append(self.start + self.env.t)
        out.actions.append(np.asarray(action, dtype=np.float32))
        for name, value in series.items():
            out.series.setdefault(name, []).append(float(value))

    @_guarded
    def stepped(self, reward: float) -> None:
        out = self.rollout
        self.decisions += 1
        self.total += reward
        out.reward_steps.append(self.start + self.env.t)
        out.rewards.append(reward)
        out.returns.append(self.total)
        self._keep_state(self.start + self.env.t)


def play(agent: Agent, env: Env, name: str, episodes: int, stride: int, camera: bool, lane: int = 0,
         lanes: int = 1, critic: bool = True) -> Rollout:
    """Run `episodes` evaluation episodes of lane `lane` (every one of the agent's `lanes` seeds sees
    the observation; only lane `lane` acts), keeping everything a recording shows: Q and the agent's
    own series only where the agent holds its trained `critic`."""
    capture = Capture(env, name, stride, camera)
    for _ in range(episodes):
        obs = env.reset()
        capture.begin()
        while True:
            o = torch.as_tensor(obs, device=agent.device).repeat(lanes, 1)
            action = agent.act(o, explore=False)
            series = explain(agent, o, action) if critic else {}
            action = action[lane].float().cpu().numpy()
            capture.act(action, {name: values[lane] for name, values in series.items()})
            st = env.step(action)
            capture.stepped(st.reward)
            obs = st.obs
            if st.last:
                break
    if capture.error is not None:
        raise RuntimeError(f"recording {name} failed: {capture.error}")
    return capture.rollout


def log_rollout(rec: rr.RecordingStream, rollout: Rollout, env: Env) -> None:
    """Send a rollout's per-state and per-step columns on the `step` and `sim_time` timelines."""
    model, p = simulation(env)[0], rollout.name
    dt = env.control_timestep

    def send(path: str, steps: list[int], columns) -> None:
        s = np.asarray(steps, dtype=np.int64)
        rec.send_columns(path, indexes=[rr.TimeColumn("step", sequence=s), rr.TimeColumn("sim_time", duration=s * dt)],
                         columns=columns)

    positions, quaternions = np.stack(rollout.geom_positions), np.stack(rollout.geom_quaternions)
    for j, g in enumerate(visible_geoms(model)):
        send(geom_path(model, p, g), rollout.episode_steps,
             rr.Transform3D.columns(translation=positions[:, j], quaternion=quaternions[:, j]))
    positions, quaternions = np.stack(rollout.positions), np.stack(rollout.quaternions)
    for j, body in enumerate(moving_bodies(model)):
        send(body_path(model, p, body), rollout.state_steps,
             rr.Transform3D.columns(translation=positions[:, j], quaternion=quaternions[:, j]))
    if rollout.frames:
        send(f"{p}/camera", rollout.frame_steps,
             rr.EncodedImage.columns(blob=rollout.frames, media_type=["image/jpeg"] * len(rollout.frames)))
    names = [model.actuator(k).name or f"actuator_{k}" for k in range(env.act_dim)]
    rec.log(f"{p}/action", rr.SeriesLines(names=names), static=True)
    send(f"{p}/action", rollout.action_steps, rr.Scalars.columns(scalars=np.stack(rollout.actions)))
    for name, values in rollout.series.items():
        send(f"{p}/{name}", rollout.action_steps, rr.Scalars.columns(scalars=values))
    send(f"{p}/reward", rollout.reward_steps, rr.Scalars.columns(scalars=rollout.rewards))
    send(f"{p}/return", rollout.reward_steps, rr.Scalars.columns(scalars=rollout.returns))
    rec.log(f"{p}/about", rr.TextDocument(rollout.about), static=True)


def blueprint(names: list[str], camera: bool, series: list[str]) -> rrb.Blueprint:
    """Per agent a column of its 3D scene over its camera; the plots of all agents on the right."""
    columns = []
    for n in names:
        views = [rrb.Spatial3DView(origin=f"/{n}/scene", name=f"{n}: 3D"),
                 rrb.TextDocumentView(origin=f"/{n}/about", name=f"{n}: what this is")]
        if camera:
            views.append(rrb.Spatial2DView(origin=f"/{n}/camera", name=f"{n}: camera"))
        columns.append(rrb.Vertical(*views))
    plots = [("return", "return"), ("reward", "reward"), ("action", "actions"),
             *((name, "Q estimate" if name == "q" else name) for name in series)]
    charts = rrb.Vertical(*(rrb.TimeSeriesView(name=title, contents=[f"/{n}/{leaf}" for n in names])
                            for leaf, title in plots))
    return rrb.Blueprint(rrb.Horizontal(*columns, charts), rrb.TimePanel(timeline="sim_time"))


def write(path: Path, rollouts: list[tuple[Rollout, Env]], application_id: str, recording_id: str,
          camera: bool) -> None:
    """Write played rollouts (each with the env that played it) into one .rrd file, atomically."""
    series = list(dict.fromkeys(name for r, _ in rollouts for name in r.series))
    bp = blueprint([r.name for r, _ in rollouts], camera, series)

    def write_to(tmp: str) -> None:
        rec = rr.RecordingStream(application_id, recording_id=recording_id)
        rec.save(tmp, default_blueprint=bp)
        for rollout, env in rollouts:
            log_scene(rec, simulation(env)[0], rollout.name)
            log_rollout(rec, rollout, env)
        rec.flush()
        rec.disconnect()

    store.atomic_write(path, write_to)


def camera_available(env: Env) -> bool:
    """Whether camera frames can be rendered here; if not, says so in one warning line."""
    error = rendering_error(env)
    if error is not None:
        print(f"harness: warning: no camera frames, recording the 3D scene only ({error})", file=sys.stderr)
    return error is None


# An agent, its env, its arithmetic, and whether it holds its trained critic (an exported policy does not).
Player = tuple[Agent, Env, contextlib.AbstractContextManager, bool]


def record_rollouts(players: dict[str, Player], path: Path, application_id: str, recording_id: str,
                    episodes: int = 1, lane: int = 0, lanes: int = 1) -> Summary:
    """Play fresh episodes of each named player and record them into one .rrd file.

    Agents hold `lanes` seeds (1: a saved policy) and lane `lane` plays, under its run's precision
    (`precision.autocast`), so that a bf16 run's policy acts as it did when it was evaluated. Give
    every env the same seed to compare agents from the same initial states.
    """
    if path.is_dir():
        raise UserError(f"{path} is a folder where the recording goes: move it, or give --out another file")
    blocked = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocked is not None:
        raise UserError(f"{blocked} is a file where the folder of the recording {path} goes: move it, or give "
                        "--out another file")
    began = time.perf_counter()
    envs = [env for _, env, _, _ in players.values()]
    camera = camera_available(envs[0])
    stride = max(env.episode_steps for env in envs) + 1
    rollouts = []
    for name, (agent, env, cast, critic) in players.items():
        with cast:
            rollout = play(agent, env, name, episodes, stride, camera, lane, lanes, critic)
        rollout.about = (f"{episodes} fresh evaluation episode(s) of a saved policy ({recording_id}), played "
                         "for this recording: they are not episodes the run scored in evals.parquet."
                         + ("" if critic else " Its policy file holds the actor only: no Q or agent series."))
        rollouts.append((rollout, env))
    write(path, rollouts, application_id, recording_id, camera)
    return Summary(path, sum(len(r.rewards) for r, _ in rollouts), sum(len(r.frames) for r, _ in rollouts),
                   time.perf_counter() - began)


def record_rollout(agent: Agent, env: Env, path: Path, application_id: str, recording_id: str, episodes: int = 1,
                   name: str = "agent", lane: int = 0, lanes: int = 1) -> Summary:
    """Record fresh evaluation episodes of lane `lane` of an agent of `lanes` seeds in `env`, under prefix `name`."""
    return record_rollouts({name: (agent, env, contextlib.nullcontext(), True)}, path, application_id, recording_id,
                           episodes, lane, lanes)


def parse_step(step: str) -> int | None:
    """'latest' -> None, else a step number."""
    if step == "latest":
        return None
    try:
        return int(step)
    except ValueError:
        raise UserError(f"--step must be 'latest' or a step number, got {step!r}") from None


def load_player(run: Path, step: int | None, code: dict[str, AgentSpec] | None = None) -> tuple[Player, dict, int]:
    """A run's saved policy, an env of the seed's own recording stream, the run's arithmetic and
    whether the policy holds its critic, with its config and step; an outside agent's class from
    `code` (`policy.agent_of`).

    The episodes it plays are new ones, not those the run scored (the file says so).
    """
    agent, step = policy.load(run, step, code=code)
    meta = store.read_config(run)
    cfg = meta["config"]
    env = make(meta["task"], meta["seed"], "record_env", cfg["episode_steps"], cfg["action_repeat"])
    # Runs from before precision was a key trained in fp32.
    cast = precision.autocast({"precision": cfg.get("precision", "fp32")}, agent.device)
    return (agent, env, cast, policy.critic_saved(run, step)), meta, step


def record_run(run: Path, step: int | None = None, out: Path | None = None, episodes: int = 1,
               code: dict[str, AgentSpec] | None = None) -> Summary:
    """Record a run's saved policy (default: the latest) to `out`, by default <run>/rollouts/step_<N>.rrd;
    an outside agent's class from `code`."""
    player, meta, step = load_player(run, step, code)
    path = out or store.rollout_path(run, step)
    # Not the id of the recording the run made while scoring that step (`agent/task/seed=S/step=N`):
    # Rerun merges the files of one id into one recording, and these are other episodes. The same
    # policy and episode count play the same episodes again, so they keep one id.
    recording_id = f"{meta['agent']}/{meta['task']}/seed={meta['seed']}/step={step}/replay/episodes={episodes}"
    return record_rollouts({meta["agent"]: player}, path, f"harness-{meta.get('suite', 'results')}",
                           recording_id, episodes)


def record_compare(directory: Path, task: str, seed: int, step: int | None = None, out: Path | None = None,
                   episodes: int = 1, code: dict[str, AgentSpec] | None = None) -> Summary:
    """Every agent with a saved policy for (task, seed) under a suite folder, from the same initial states;
    outside agents' classes from `code`."""
    check_task(task)
    runs = [r for r in store.runs_of(directory, task, seed) if store.policy_steps(r)]
    if not runs:
        raise UserError(f"no saved policies for task {task} seed {seed} under {directory}")
    players, steps = {}, []
    for run in runs:
        player, meta, n = load_player(run, step, code)
        players[meta["agent"]] = player
        steps.append(f"{meta['agent']}={n}")
    path = out or store.compare_rollout_path(directory, task, seed, step)
    recording_id = f"compare/{task}/seed={seed}/{','.join(steps)}/episodes={episodes}"
    return record_rollouts(players, path, f"harness-{meta.get('suite', 'results')}", recording_id, episodes)


def find_run(directory: Path, agent: str, task: str, seed: int) -> Path:
    """The run folder of (agent, task, seed) under a suite folder, or a UserError that says what exists."""
    check_task(task)
    agents = sorted({store.run_id(r)[0] for r in store.run_dirs(directory)})
    if agent not in agents:
        raise unknown("agent", agent, agents)
    run = store.run_in(directory, agent, task, seed)
    if not run.is_dir():
        have = [f"{a}/{t}/seed={s}" for a, t, s in map(store.run_id, store.runs_of(directory, task))]
        raise UserError(f"no run {agent}/{task}/seed={seed} under {directory}"
                        + (f"; runs of {task}: {', '.join(have)}" if have else ""))
    return run
