"""The learner's fast path: the package's network run with explicit parameters, feature-major.

Every loss runs ``DuelingQModule(MultiAgentDuelingNet)`` through
``MultiAgentDuelingNet.forward_with`` (no parameter swap); any other agent network goes through
torchrl's ``params.to_module``. Both must give the same losses, priorities and gradients, for
every algorithm, with online and target parameters that differ.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_gdq.train import builders, load_config

ALGOS = ["gdq", "gdq_paper", "iql", "vdn", "qmix"]


def _batch(cfg, env, batch: int = 32) -> TensorDict:
    """Random transitions in the trainer's layout: observations, branch actions, per-robot
    n-step returns, terminations (some), window lengths, the QMIX state."""
    g = torch.Generator().manual_seed(0)
    n = cfg.env.n_robots
    obs = env.full_observation_spec["agents", "observation"].shape[-1]
    state = env.full_observation_spec["state"].shape[-1]
    term = torch.rand(batch, n, 1, generator=g) < 0.2
    return TensorDict(
        {
            ("agents", "observation"): torch.randn(batch, n, obs, generator=g),
            ("agents", "action"): torch.randint(5, (batch, n, 2), generator=g),
            "state": torch.randn(batch, state, generator=g),
            "steps_to_next_obs": torch.randint(1, 11, (batch, 1), generator=g),
            "priority_weight": torch.rand(batch, generator=g) + 0.5,
            ("next", "agents", "observation"): torch.randn(batch, n, obs, generator=g),
            ("next", "agents", "reward"): torch.randn(batch, n, 1, generator=g),
            ("next", "agents", "terminated"): term,
            ("next", "agents", "done"): term.clone(),
            ("next", "state"): torch.randn(batch, state, generator=g),
        },
        [batch],
    )


@pytest.mark.parametrize("algo", ALGOS)
def test_fast_path_equals_torchrls_functional_call(algo):
    """Losses, ``td_error`` and every parameter's gradient agree to float tolerance between
    ``forward_with`` and ``params.to_module`` (the path a foreign agent network takes)."""
    cfg = load_config(overrides=[f"algo={algo}", "env.n_robots=3", "env.num_envs=2"])
    env = builders.make_env(cfg)
    torch.manual_seed(0)
    loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    assert loss._own_network  # the training network takes the fast path
    with torch.no_grad():  # the target network differs from the online one
        for target in loss.target_agent_network_params.values(True, True):
            target.mul_(0.5).add_(0.1)
    data = _batch(cfg, env)
    results = []
    for fast in (True, False):
        loss._own_network = fast
        td = data.clone()
        out = loss(td)
        grads = torch.autograd.grad(out["loss"], list(loss.parameters()), allow_unused=True)
        results.append((out.detach(), td["td_error"], grads))
    (out_a, td_a, g_a), (out_b, td_b, g_b) = results
    for key in list(out_a.keys()):
        torch.testing.assert_close(out_a[key], out_b[key], msg=key)
    torch.testing.assert_close(td_a, td_b)
    assert sum(g is not None for g in g_a) > 0
    for a, b in zip(g_a, g_b, strict=True):
        if a is None or b is None:
            assert a is None and b is None
        else:
            torch.testing.assert_close(a, b)


def test_forward_with_uses_the_given_parameters_not_the_modules():
    """The target pass reads the target parameters: zeroed copies give zero outputs while the
    module's own parameters still give its outputs."""
    cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2"])
    env = builders.make_env(cfg)
    net = builders.make_qnet(cfg, env).module
    obs = torch.randn(4, 2, env.full_observation_spec["agents", "observation"].shape[-1])
    zeros = TensorDict.from_module(net).data.clone().zero_()
    for out in net.forward_with(zeros, obs):
        assert out.abs().sum() == 0
    for own, given in zip(
        net(obs), net.forward_with(TensorDict.from_module(net), obs), strict=True
    ):
        torch.testing.assert_close(own, given)


def test_keys_moved_by_set_keys_leave_the_fast_path():
    """After ``set_keys`` points the loss at keys the network does not write, the loss no
    longer reads the network's outputs directly: it looks for the keys and names the missing
    one, as with any other network."""
    cfg = load_config(overrides=["algo=iql", "env.n_robots=2", "env.num_envs=2"])
    env = builders.make_env(cfg)
    loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    assert loss._own_network
    loss.set_keys(state_value=("agents", "v"))
    assert not loss._own_network
    with pytest.raises(KeyError, match="'v'"):
        loss(_batch(cfg, env, batch=4))
    loss.set_keys(state_value=("agents", "state_value"))
    assert loss._own_network
