"""The update math of SAC, TD3 and DDPG, checked against direct computations."""

import copy
import math

import numpy as np
import pytest
import torch

from agents import ddpg, nets, sac, td3
from agents.lanes import lane_state
from agents.nets import LaneLinear, LaneOutput, lane_randn, polyak
from harness.precision import autocast
from harness.seeding import agent_streams

CPU = torch.device("cpu")


def small(defaults: dict, **kw) -> dict:
    return {**defaults, "hidden": 16, **kw}


def batch(seeds: int, b: int, obs_dim: int, act_dim: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(seeds, b, obs_dim, generator=g),
        "action": torch.rand(seeds, b, act_dim, generator=g) * 2 - 1,
        "reward": torch.rand(seeds, b, generator=g),
        "next_obs": torch.randn(seeds, b, obs_dim, generator=g),
        "not_done": (torch.rand(seeds, b, generator=g) > 0.3).float(),
    }


def scramble(*modules: torch.nn.Module) -> None:
    """Move target networks away from the online ones they start as copies of, so that a formula
    that read the wrong one shows."""
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for module in modules:
            for p in module.parameters():
                p.add_(0.1 * torch.randn(p.shape, generator=g))


def replay_noise(agent, states: list) -> None:
    """Put the agent's noise generators back where `states` left them, to draw the same noise again."""
    for g, state in zip(agent.generators, states):
        g.set_state(state)


def test_squashed_log_prob_matches_torch_transformed_distribution():
    mean = torch.tensor([[0.3, -1.0]], dtype=torch.float64)
    log_std = torch.tensor([[-0.5, 0.4]], dtype=torch.float64)
    u = torch.tensor([[1.2, -0.7]], dtype=torch.float64)
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()), [torch.distributions.TanhTransform()])
    expected = dist.log_prob(torch.tanh(u)).sum(-1)
    assert torch.allclose(sac.squashed_log_prob(u, mean, log_std), expected, atol=1e-9)


def test_squashed_density_integrates_to_one():
    # Numeric reference: integrate exp(log pi(a)) over a in (-1, 1) through a = tanh(u).
    u = torch.linspace(-12, 12, 200_001, dtype=torch.float64).unsqueeze(-1)
    mean, log_std = torch.tensor([0.8], dtype=torch.float64), torch.tensor([0.3], dtype=torch.float64)
    log_p = sac.squashed_log_prob(u, mean, log_std)
    da_du = 1 - torch.tanh(u.squeeze(-1)) ** 2
    assert torch.trapezoid(log_p.exp() * da_du, u.squeeze(-1)).item() == pytest.approx(1.0, abs=1e-6)


def test_squashed_log_prob_is_finite_where_tanh_saturates():
    u = torch.tensor([[25.0], [-25.0]])
    logp = sac.squashed_log_prob(u, torch.zeros(1), torch.zeros(1))
    naive = (torch.distributions.Normal(0.0, 1.0).log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)).squeeze(-1)
    assert torch.isinf(naive).all() and torch.isfinite(logp).all()
    # log(1 - tanh(u)^2) ~ log 4 - 2|u| for large |u|
    expected = -0.5 * 25.0**2 - 0.5 * math.log(2 * math.pi) - (math.log(4) - 50.0)
    assert logp[0].item() == pytest.approx(expected, rel=1e-5)


def test_sac_target_is_clipped_double_q_minus_entropy_term():
    agent = sac.SAC(*agent_streams([0, 1]), 3, 2, small(sac.DEFAULTS, alpha=0.3), CPU)
    scramble(agent.critic_target)
    b = batch(2, 8, 3, 2)
    states = [g.get_state() for g in agent.generators]
    y = agent.target(b["reward"], b["next_obs"], b["not_done"])
    replay_noise(agent, states)
    with torch.no_grad():
        noise = lane_randn(agent.generators, (8, 2), CPU)
        mean, log_std = agent.actor(b["next_obs"])
        u = mean + log_std.exp() * noise
        logp = sac.squashed_log_prob(u, mean, log_std)
        q1, q2 = agent.critic_target(b["next_obs"], torch.tanh(u))
        expected = b["reward"] + 0.99 * b["not_done"] * (torch.minimum(q1, q2) - 0.3 * logp)
    assert torch.allclose(y, expected, atol=1e-6)


def test_sac_gradients_are_those_of_its_critic_and_actor_losses():
    # Recomputed from the networks as each loss saw them: the critic's from the target before the
    # update, the actor's from the critic after its step, on the same noise draws (target's first).
    # The actor's backward must leave the critic's gradient as the critic's loss left it.
    agent = sac.SAC(*agent_streams([0, 1]), 3, 2, small(sac.DEFAULTS, alpha=0.3), CPU)
    scramble(agent.critic_target)
    actor, critic, critic_target = (copy.deepcopy(m) for m in (agent.actor, agent.critic, agent.critic_target))
    b = batch(2, 16, 3, 2)
    states = [g.get_state() for g in agent.generators]
    agent.update(b)
    replay_noise(agent, states)
    with torch.no_grad():
        next_act, next_logp = actor.sample(b["next_obs"], agent._noise(16))
        next_q = critic_target(b["next_obs"], next_act).min(0).values
        y = b["reward"] + 0.99 * b["not_done"] * (next_q - 0.3 * next_logp)
    critic_loss = ((critic(b["obs"], b["action"]) - y) ** 2).mean(-1).sum()
    expected = torch.autograd.grad(critic_loss, list(critic.parameters()))
    assert all(torch.allclose(p.grad, e, atol=1e-6) for p, e in zip(agent.critic.parameters(), expected))
    act, logp = actor.sample(b["obs"], agent._noise(16))
    q1, q2 = agent.critic(b["obs"], act)
    actor_loss = (0.3 * logp - torch.minimum(q1, q2)).mean(-1).sum()
    expected = torch.autograd.grad(actor_loss, list(actor.parameters()))
    assert all(torch.allclose(p.grad, e, atol=1e-6) for p, e in zip(agent.actor.parameters(), expected))


def test_alpha_gradient_is_alpha_times_the_entropy_above_a_target_of_minus_dim_a():
    # Three action dimensions: the target entropy is -3, and a target of 0, -1 or -dim/2 would
    # change the gradient, not only (as the sign test below checks) possibly its sign.
    agent = sac.SAC(*agent_streams([0, 1]), 4, 3, small(sac.DEFAULTS, alpha=0.5), CPU)
    metrics = agent.update(batch(2, 32, 4, 3))
    assert torch.allclose(metrics["alpha"], torch.full((2,), 0.5))
    assert torch.allclose(agent.log_alpha.grad, 0.5 * (metrics["entropy"] + 3.0))


def test_truncated_transitions_bootstrap_and_terminal_ones_do_not():
    agent = sac.SAC(*agent_streams([0]), 3, 1, small(sac.DEFAULTS), CPU)
    b = batch(1, 4, 3, 1)
    terminal = agent.target(b["reward"], b["next_obs"], torch.zeros(1, 4))
    truncated = agent.target(b["reward"], b["next_obs"], torch.ones(1, 4))
    assert torch.equal(terminal, b["reward"])
    assert not torch.allclose(truncated, b["reward"])


# raw 0.36 gives log std -0.3: tanh(N(0, 0.74)) is nearly uniform, entropy far above -dim(A);
# raw -10 gives log std -5, entropy far below it.
@pytest.mark.parametrize("log_std_bias, direction", [(0.36, -1), (-10.0, +1)])
def test_alpha_falls_above_target_entropy_and_rises_below(log_std_bias, direction):
    agent = sac.SAC(*agent_streams([0]), 3, 2, small(sac.DEFAULTS), CPU)
    with torch.no_grad():  # push log std to its upper (wide policy) or lower (narrow) bound
        last = agent.actor.net[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[..., 2:] = log_std_bias
        agent.actor_opt = torch.optim.SGD(agent.actor.parameters(), lr=0.0)
    before = agent.log_alpha.item()
    metrics = agent.update(batch(1, 64, 3, 2))
    entropy = metrics["entropy"].item()
    assert (entropy > agent.target_entropy) == (direction < 0)
    assert np.sign(agent.log_alpha.item() - before) == direction


def test_fixed_alpha_stays_fixed():
    agent = sac.SAC(*agent_streams([0]), 3, 2, small(sac.DEFAULTS, alpha=0.2, learn_alpha=False), CPU)
    agent.update(batch(1, 16, 3, 2))
    assert agent.log_alpha.exp().item() == pytest.approx(0.2)


def test_polyak_update():
    g = [torch.Generator().manual_seed(0)]
    online, target = LaneLinear(g, 3, 2), LaneLinear(g, 3, 2)
    t0, o0 = target.weight.detach().clone(), online.weight.detach().clone()
    polyak(target, online, 0.005)
    assert torch.allclose(target.weight, 0.995 * t0 + 0.005 * o0, atol=1e-7)


def lane_grads(module: torch.nn.Module, lane: int, lanes: int) -> dict[str, torch.Tensor]:
    """Seed `lane`'s slice of every gradient of `module`, as `lane_state` slices its weights."""
    return {name: p.grad[lane * (p.shape[0] // lanes):(lane + 1) * (p.shape[0] // lanes)]
            for name, p in module.named_parameters()}


@pytest.mark.parametrize("n", [12, 20, 40])
def test_a_lanes_adam_step_does_not_depend_on_the_lanes_beside_it(n):
    # A lane's n values sit at offset k * n of the stacked tensor; an optimizer whose rounding
    # depends on the offset (torch's fused CPU Adam: vector loop against scalar tail) parts them.
    g = torch.Generator().manual_seed(0)
    stacked = torch.randn(3, n, generator=g).requires_grad_()
    alone = stacked[1:2].detach().clone().requires_grad_()
    opt_stacked, opt_alone = nets.adam([stacked], 1e-3), nets.adam([alone], 1e-3)
    for _ in range(1000):
        grad = torch.randn(3, n, generator=g)
        stacked.grad, alone.grad = grad, grad[1:2].clone()
        opt_stacked.step()
        opt_alone.step()
    assert torch.equal(stacked[1:2], alone)


@pytest.mark.parametrize("module, cls", [(sac, sac.SAC), (td3, td3.TD3), (ddpg, ddpg.DDPG)])
def test_each_seed_of_a_group_updates_exactly_as_it_would_alone(module, cls):
    # The agents sum their losses over seeds: lane k's gradient is then seed k's own, the one a
    # 1-seed agent gets. A mean over seeds would scale every gradient by 1/S (which Adam, being
    # scale-free, nearly hides in the weights), so the gradients are compared as well.
    # Six action dimensions and many updates: a rounding that depends on a lane's place in the
    # stacked tensors (fused Adam's, `nets.adam`) shows only now and then, and only where a
    # lane's share of a tensor is not a multiple of the vector width.
    cfg = small(module.DEFAULTS)
    group = cls(*agent_streams([0, 1]), 3, 6, cfg, CPU)
    alone = [cls(*agent_streams([k]), 3, 6, cfg, CPU) for k in (0, 1)]
    for step in range(200):  # fused Adam parted the lanes within 200 updates; TD3's actor steps every second
        b = batch(2, 16, 3, 6, seed=step)
        metrics = group.update(b)
        for k, agent in enumerate(alone):
            own = agent.update({key: value[k:k + 1] for key, value in b.items()})
            assert metrics.keys() == own.keys() and all(torch.equal(metrics[m][k:k + 1], own[m]) for m in own)
    modules = {name: part for name, part in group.parts().items() if isinstance(part, torch.nn.Module)}
    assert {"actor", "critic"} <= set(modules)
    for k, agent in enumerate(alone):
        for name, part in modules.items():
            mine, its = lane_state(part, k, 2), agent.parts()[name].state_dict()
            assert mine.keys() == its.keys() and all(torch.equal(mine[key], its[key]) for key in its), name
        for name in ("critic", "actor"):
            mine, its = lane_grads(modules[name], k, 2), lane_grads(agent.parts()[name], 0, 1)
            assert all(torch.equal(mine[key], its[key]) for key in its), name
        if cls is sac.SAC:
            assert torch.equal(group.log_alpha.grad[k:k + 1], agent.log_alpha.grad)
            assert torch.equal(group.log_alpha[k:k + 1], agent.log_alpha)


class Recorder(torch.nn.Module):
    """Wraps a critic and keeps the actions it was asked about."""

    def __init__(self, critic):
        super().__init__()
        self.critic, self.actions = critic, []

    def forward(self, obs, act):
        self.actions.append(act.detach().clone())
        return self.critic(obs, act)


def test_td3_target_smoothing_noise_is_clipped_and_actions_stay_in_bounds():
    agent = td3.TD3(*agent_streams([0, 1]), 3, 2, small(td3.DEFAULTS, policy_noise=5.0), CPU)
    agent.critic_target = Recorder(agent.critic_target)
    b = batch(2, 256, 3, 2)
    agent.target(b["reward"], b["next_obs"], b["not_done"])
    act = agent.critic_target.actions[0]
    mu = agent.actor_target(b["next_obs"])
    noise = act - mu
    inside = (act > -1 + 1e-6) & (act < 1 - 1e-6)
    assert act.abs().max() <= 1.0
    assert noise[inside].abs().max() <= 0.5 + 1e-6
    assert noise[inside].abs().max() > 0.45  # with std 5, the clip is reached


def test_td3_target_is_the_twin_minimum_of_the_target_networks_at_a_smoothed_action():
    agent = td3.TD3(*agent_streams([0, 1]), 3, 2, small(td3.DEFAULTS), CPU)
    scramble(agent.actor_target, agent.critic_target)
    b = batch(2, 8, 3, 2)
    states = [g.get_state() for g in agent.generators]
    y = agent.target(b["reward"], b["next_obs"], b["not_done"])
    replay_noise(agent, states)
    with torch.no_grad():
        eps = (0.2 * lane_randn(agent.generators, (8, 2), CPU)).clamp(-0.5, 0.5)
        q1, q2 = agent.critic_target(b["next_obs"], (agent.actor_target(b["next_obs"]) + eps).clamp(-1, 1))
    assert torch.allclose(y, b["reward"] + 0.99 * b["not_done"] * torch.minimum(q1, q2), atol=1e-6)


@pytest.mark.parametrize("module, cls", [(td3, td3.TD3), (ddpg, ddpg.DDPG)])
def test_a_deterministic_actor_ascends_its_first_critic(module, cls):
    # The actor's gradient is that of -Q1(s, pi(s)), Q1 as the critic's step left it (TD3 does not
    # take the twin minimum here).
    agent = cls(*agent_streams([0, 1]), 3, 2, small(module.DEFAULTS), CPU)
    if cls is td3.TD3:
        agent.update(batch(2, 16, 3, 2, seed=1))  # its actor steps on every second update
    actor = copy.deepcopy(agent.actor)
    b = batch(2, 16, 3, 2)
    agent.update(b)
    loss = -agent.critic(b["obs"], actor(b["obs"]))[0].mean(-1).sum()
    expected = torch.autograd.grad(loss, list(actor.parameters()))
    assert all(torch.allclose(p.grad, e, atol=1e-6) for p, e in zip(agent.actor.parameters(), expected))


def params(module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in module.parameters()]).clone()


@pytest.mark.parametrize("module, cls", [(sac, sac.SAC), (td3, td3.TD3), (ddpg, ddpg.DDPG)])
def test_targets_follow_the_online_networks_by_polyak_averaging_after_each_update(module, cls):
    # tau far from its default and targets moved away from the online networks: a target update
    # that is missing, misweighted or made before the online step would show.
    agent = cls(*agent_streams([0, 1]), 3, 2, small(module.DEFAULTS, tau=0.3), CPU)
    pairs = [(agent.critic_target, agent.critic)]
    if cls is not sac.SAC:
        pairs.append((agent.actor_target, agent.actor))
    scramble(*(target for target, _ in pairs))
    for i in range(2):
        before = [params(target) for target, _ in pairs]
        agent.update(batch(2, 16, 3, 2, seed=i))
        delayed = cls is td3.TD3 and i == 0  # TD3's targets move with its actor, every second update
        for (target, online), old in zip(pairs, before):
            expected = old if delayed else 0.7 * old + 0.3 * params(online)
            assert torch.allclose(params(target), expected, atol=1e-6)


def test_td3_actor_and_targets_update_every_second_critic_step():
    agent = td3.TD3(*agent_streams([0]), 3, 2, small(td3.DEFAULTS), CPU)
    b = batch(1, 16, 3, 2)
    for i in range(1, 7):
        before = [params(m) for m in (agent.actor, agent.actor_target, agent.critic_target, agent.critic)]
        metrics = agent.update(b)
        after = [params(m) for m in (agent.actor, agent.actor_target, agent.critic_target, agent.critic)]
        changed = [not torch.equal(x, y) for x, y in zip(before, after)]
        assert changed == [i % 2 == 0] * 3 + [True]
        assert ("actor_loss" in metrics) == (i % 2 == 0)


def test_ddpg_actor_and_targets_update_every_step():
    agent = ddpg.DDPG(*agent_streams([0]), 3, 2, small(ddpg.DEFAULTS), CPU)
    b = batch(1, 16, 3, 2)
    for _ in range(3):
        before = [params(m) for m in (agent.actor, agent.actor_target, agent.critic_target)]
        agent.update(b)
        after = [params(m) for m in (agent.actor, agent.actor_target, agent.critic_target)]
        assert all(not torch.equal(x, y) for x, y in zip(before, after))


def test_ddpg_target_uses_target_networks_without_smoothing():
    agent = ddpg.DDPG(*agent_streams([0]), 3, 2, small(ddpg.DEFAULTS), CPU)
    scramble(agent.actor_target, agent.critic_target)
    b = batch(1, 8, 3, 2)
    y = agent.target(b["reward"], b["next_obs"], b["not_done"])
    with torch.no_grad():
        q = agent.critic_target(b["next_obs"], agent.actor_target(b["next_obs"]))[0]
    assert torch.allclose(y, b["reward"] + 0.99 * b["not_done"] * q)


@pytest.mark.parametrize("module, cls", [(sac, sac.SAC), (td3, td3.TD3), (ddpg, ddpg.DDPG)])
def test_evaluation_actions_are_noise_free(module, cls):
    agent = cls(*agent_streams([0, 1]), 3, 2, small(module.DEFAULTS), CPU)
    obs = torch.randn(2, 3)
    a, b = agent.act(obs, explore=False), agent.act(obs, explore=False)
    assert torch.equal(a, b)
    assert not torch.equal(agent.act(obs, explore=True), agent.act(obs, explore=True))
    if cls is sac.SAC:
        assert torch.allclose(a, torch.tanh(agent.actor(obs.unsqueeze(1))[0]).squeeze(1))
    else:
        assert torch.allclose(a, agent.actor(obs.unsqueeze(1)).squeeze(1))


@pytest.mark.parametrize("module, cls", [(sac, sac.SAC), (td3, td3.TD3), (ddpg, ddpg.DDPG)])
def test_bf16_actor_step_sees_the_critic_after_its_step(module, cls):
    # Reference: autocast with its weight cache cleared after every optimizer step, so each
    # forward after a step casts the new weights. The harness's bf16 context must match it; the
    # default cache would hand the actor's loss the critic's pre-step bf16 weights.
    cfg = {**small(module.DEFAULTS), "precision": "bf16"}
    agent = cls(*agent_streams([0, 1]), 5, 2, cfg, CPU)
    reference = cls(*agent_streams([0, 1]), 5, 2, cfg, CPU)
    for opt in (reference.critic_opt, reference.actor_opt):
        step = opt.step
        opt.step = lambda step=step: (step(), torch.clear_autocast_cache())
    for k in range(2):  # TD3's actor steps on the second update
        b = batch(2, 32, 5, 2, seed=k)
        with autocast(cfg, CPU):
            agent.update(b)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            reference.update(b)
    for p, q in zip(agent.actor.parameters(), reference.actor.parameters()):
        assert torch.equal(p, q)


@pytest.mark.parametrize("module, cls", [(sac, sac.SAC), (td3, td3.TD3), (ddpg, ddpg.DDPG)])
def test_bf16_relu_gives_the_bits_of_torchs_relu_through_training(module, cls, monkeypatch):
    # `nets.ReLU` takes bf16 activations through their int16 view; training with torch's own
    # ReLU instead must give the same bits, forward and backward.
    cfg = {**small(module.DEFAULTS), "precision": "bf16"}
    batches = [batch(2, 32, 5, 2, seed=k) for k in range(4)]  # TD3's actor steps every second update

    def train() -> list[torch.Tensor]:
        agent = cls(*agent_streams([0, 1]), 5, 2, cfg, CPU)
        for b in batches:
            with autocast(cfg, CPU):
                agent.update(b)
        return [p.detach().clone() for part in agent.parts().values() if isinstance(part, torch.nn.Module)
                for p in part.parameters()]

    fast = train()
    monkeypatch.setattr(nets.ReLU, "forward", lambda self, x: torch.relu_(x))
    plain = train()
    assert len(fast) == len(plain) > 0
    for p, q in zip(fast, plain):
        assert torch.equal(p, q)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_relu_and_its_gradient_match_torch(dtype):
    x = torch.randn(3, 64, 33).to(dtype)
    x[0, 0, :3] = torch.tensor([0.0, -0.0, float("inf")])
    ours, ref = x.clone().requires_grad_(), x.clone().requires_grad_()
    upstream = torch.randn(3, 64, 33).to(dtype)
    y = nets.ReLU()(ours * 1)  # through a product: the in-place ReLU needs a non-leaf input
    z = torch.relu(ref * 1)
    (y * upstream).sum().backward()
    (z * upstream).sum().backward()
    assert torch.equal(y, z) and torch.equal(ours.grad, ref.grad)


@pytest.mark.parametrize("lanes, n_out", [(1, 1), (4, 1), (3, 6)])
def test_bf16_output_layer_keeps_fp32_accuracy_and_the_bf16_gradient(lanes, n_out):
    # Q values on DMC reach ~100, where bf16 spaces its numbers 0.5 apart.
    layer = LaneOutput([torch.Generator().manual_seed(k) for k in range(lanes)], 256, n_out)
    with torch.no_grad():
        layer.bias.fill_(90.0)
    x = torch.rand(lanes, 64, 256).bfloat16()
    with autocast({"precision": "bf16"}, CPU):
        y = layer(x)
    w = layer.weight.bfloat16().double()
    exact = torch.baddbmm(layer.bias.double(), x.double(), w)
    assert y.dtype == torch.float32
    assert (y.double() - exact).abs().max() < 1e-3
    plain = torch.baddbmm(layer.bias.bfloat16(), x, layer.weight.bfloat16())  # what autocast alone gives
    assert (plain.double() - exact).abs().max() > 0.05
    upstream = torch.randn_like(y)
    (y * upstream).sum().backward()
    expected = x.double().transpose(1, 2) @ upstream.double()
    assert (layer.weight.grad.double() - expected).abs().max() < 0.01 * expected.abs().max()  # bf16 backward
    assert torch.allclose(layer.bias.grad, upstream.sum(1, keepdim=True))


def test_bf16_q_values_and_policy_outputs_are_fp32():
    agent = sac.SAC(*agent_streams([0, 1]), 5, 2, small(sac.DEFAULTS, precision="bf16"), CPU)
    b = batch(2, 8, 5, 2)
    with autocast({"precision": "bf16"}, CPU):
        q = agent.critic(b["obs"], b["action"])
        mean, log_std = agent.actor(b["obs"])
    assert q.dtype == mean.dtype == log_std.dtype == torch.float32


def test_soft_return_counts_rewards_from_0_and_entropy_bonuses_from_1():
    from harness.scoring import soft_return

    rewards, log_probs, alpha, gamma = np.array([1.0, 2.0, 3.0]), np.array([-0.5, -1.0, -2.0]), 0.1, 0.9
    by_hand = 1.0 + 0.9 * (2.0 - 0.1 * -1.0) + 0.81 * (3.0 - 0.1 * -2.0)  # a0's log-prob does not count
    assert soft_return(rewards, log_probs, alpha, gamma) == pytest.approx(by_hand)
    assert soft_return(rewards, log_probs, 0.0, gamma) == pytest.approx(1.0 + 0.9 * 2.0 + 0.81 * 3.0)


def test_a_soft_critic_is_measured_on_its_own_policy_and_a_plain_one_is_not(tmp_path):
    """SAC groups write values.parquet (stochastic episodes on their own env stream); TD3 writes none."""
    import pandas as pd

    from harness import suite
    from harness.loop import GroupSpec, train_group

    settings = {"steps": 200, "eval_every": 100, "eval_episodes": 1, "episode_steps": 50, "init_steps": 100,
                "batch_size": 16, "hidden": 16, "record": False, "value_episodes": 3, "precision": "fp32"}
    for agent in ("sac", "td3"):
        cfg = suite.load("smoke").config(agent, "cartpole-swingup", settings)
        train_group(GroupSpec("smoke", agent, "cartpole-swingup", [0, 1], cfg, tmp_path), lambda p: None)
    run = tmp_path / "smoke" / "runs" / "agent=sac" / "task=cartpole-swingup" / "seed=0"
    values, evals = pd.read_parquet(run / "values.parquet"), pd.read_parquet(run / "evals.parquet")
    assert sorted(values["step"].unique()) == [0, 100, 200] and len(values) == 9
    assert (values["alpha"] > 0).all() and (values["soft_return"] > values["discounted_return"]).all()
    assert not values["return"].isin(evals["return"]).any()  # other episodes than the scored ones
    plain = tmp_path / "smoke" / "runs" / "agent=td3" / "task=cartpole-swingup" / "seed=0" / "values.parquet"
    assert len(pd.read_parquet(plain)) == 0


def test_measuring_a_soft_critic_changes_nothing_that_trains(tmp_path):
    """The value episodes draw their policy noise from a stream of their own (value_noise): with
    them or without, training sees the same random numbers, so evals.parquet is the same bit for bit."""
    import pandas as pd

    from harness import suite
    from harness.loop import GroupSpec, train_group

    evals = {}
    for episodes in (0, 2):
        settings = {"steps": 400, "eval_every": 100, "eval_episodes": 1, "episode_steps": 50, "init_steps": 100,
                    "batch_size": 16, "hidden": 16, "record": False, "value_episodes": episodes,
                    "precision": "fp32"}
        cfg = suite.load("smoke").config("sac", "cartpole-swingup", settings)
        out = tmp_path / str(episodes)
        train_group(GroupSpec("smoke", "sac", "cartpole-swingup", [0, 1], cfg, out), lambda p: None)
        run = out / "smoke" / "runs" / "agent=sac" / "task=cartpole-swingup" / "seed=1"
        evals[episodes] = pd.read_parquet(run / "evals.parquet").drop(columns="wall_time_s")
        if episodes:
            assert len(pd.read_parquet(run / "values.parquet")) == 5 * 2  # measured at 0, 100, ..., 400
    pd.testing.assert_frame_equal(evals[0], evals[2])
