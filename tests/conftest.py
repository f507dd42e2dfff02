"""Fixtures for the network/loss tests: stub networks whose outputs are known by hand."""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules.models.multiagent import Mixer


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it holds or ``timeout_s`` passed; whether it held."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)
    return True


def rliable_missing() -> str | None:
    """Why rliable (the ``bench`` extra) does not import here, or ``None`` when it does."""
    try:
        from rliable import library, metrics  # noqa: F401
    except (ImportError, TypeError) as err:
        return f"rliable (the 'bench' extra) does not import here: {err}"
    return None


needs_rliable = pytest.mark.skipif(rliable_missing() is not None, reason=str(rliable_missing()))


class StubDuelingNet(nn.Module):
    """Reads V and A straight from the observation, scaled by parameters.

    ``obs[..., 0]`` is V, ``obs[..., 1:]`` the advantages ``[D, K]``:
    ``V = v_scale * obs[..., :1]``, ``A = a_scale * obs[..., 1:]`` (``a_scale`` ``[D, K]``),
    ``Q = V + A - mean_a A``. With ``v_scale = 1, a_scale = 1`` the online outputs are the
    observation itself; the tests set other values on the target copy.
    """

    def __init__(self, branches: int, choices: int):
        super().__init__()
        self.branches, self.choices = branches, choices
        self.v_scale = nn.Parameter(torch.ones(1))
        self.a_scale = nn.Parameter(torch.ones(branches, choices))

    def forward(self, obs):
        v = obs[..., :1] * self.v_scale
        a = obs[..., 1:].unflatten(-1, (self.branches, self.choices)) * self.a_scale
        return v, a, v.unsqueeze(-1) + a - a.mean(-1, keepdim=True)


class LinearMixer(Mixer):
    """``V_G = sum_i c_i v_i + b`` with ``c = coef``, ``b = bias`` (hand-settable)."""

    def __init__(self, n_agents: int):
        super().__init__(
            n_agents=n_agents, needs_state=False, state_shape=torch.Size([]), device="cpu"
        )
        self.coef = nn.Parameter(torch.ones(n_agents))
        self.bias = nn.Parameter(torch.zeros(1))

    def mix(self, value, state):
        return (value.squeeze(-1) * self.coef).sum(-1, keepdim=True) + self.bias


def _stub_qnet(branches: int, choices: int, group: str = "agents") -> TensorDictModule:
    return TensorDictModule(
        StubDuelingNet(branches, choices),
        in_keys=[(group, "observation")],
        out_keys=[(group, "state_value"), (group, "advantage"), (group, "action_value")],
    )


def _linear_mixer(n_agents: int, in_key, out_key) -> TensorDictModule:
    return TensorDictModule(LinearMixer(n_agents), in_keys=[in_key], out_keys=[out_key])


def _batch(
    B: int,
    N: int,
    D: int,
    K: int,
    *,
    terminated=None,
    steps=None,
    weight=None,
    obs_features: int | None = None,
    group: str = "agents",
    seed: int = 0,
) -> TensorDict:
    """A replay batch of n-step transitions in the docs/keys.md layout."""
    g = torch.Generator().manual_seed(seed)
    F = obs_features if obs_features is not None else 1 + D * K
    if terminated is None:
        terminated = torch.zeros(B, N, 1, dtype=torch.bool)
    data = {
        (group, "observation"): torch.randn(B, N, F, generator=g),
        (group, "action"): torch.randint(K, (B, N, D), generator=g),
        ("next", group, "observation"): torch.randn(B, N, F, generator=g),
        ("next", group, "reward"): torch.randn(B, N, 1, generator=g),
        ("next", group, "terminated"): terminated,
        ("next", group, "done"): terminated.clone(),
    }
    if steps is not None:
        data["steps_to_next_obs"] = steps
    if weight is not None:
        data["priority_weight"] = weight
    return TensorDict(data, [B])


@pytest.fixture
def stub_qnet():
    return _stub_qnet


@pytest.fixture
def linear_mixer():
    return _linear_mixer


@pytest.fixture
def make_batch():
    return _batch


# -- by-hand references (plain Python scalars, one agent at a time) -------------------------
def _elementwise(x: float, loss_function: str) -> float:
    if loss_function == "l2":
        return x * x
    return 0.5 * x * x if abs(x) < 1 else abs(x) - 0.5  # smooth_l1


def _hand_agents(data: TensorDict, D: int, K: int, target_scales=None) -> list[list[dict]]:
    """Per transition b and agent i, from the stub net (online scales 1, target ``target_scales``):

    ``q``: ``[Q_i^d(s, a_d) for d]``, ``v``: ``V_i(s)``, ``v_next`` / ``v_next_online``:
    ``V_i(s')`` of the target / online net, ``adv_next``: ``mean_d Ã_i^d(s', a*_d)`` with
    ``a*_d = argmax_k A_online`` and ``Ã`` of the target net (online when ``target_scales`` is None).
    """

    def dueling(row, v_scale, a_scale):
        v = row[0] * v_scale
        return v, [[row[1 + d * K + k] * a_scale[d][k] for k in range(K)] for d in range(D)]

    def centred(adv_d, k):
        return adv_d[k] - sum(adv_d) / len(adv_d)

    online = (1.0, [[1.0] * K for _ in range(D)])
    target = online if target_scales is None else target_scales
    obs, nobs = (
        data["agents", "observation"].tolist(),
        data["next", "agents", "observation"].tolist(),
    )
    act = data["agents", "action"].tolist()
    out = []
    for b in range(len(obs)):
        row = []
        for i in range(len(obs[b])):
            v, adv = dueling(obs[b][i], *online)
            vn_on, adv_on = dueling(nobs[b][i], *online)
            vn_t, adv_t = dueling(nobs[b][i], *target)
            best = [max(range(K), key=lambda k, d=d: adv_on[d][k]) for d in range(D)]
            row.append(
                dict(
                    q=[v + centred(adv[d], act[b][i][d]) for d in range(D)],
                    v=v,
                    v_next=vn_t,
                    v_next_online=vn_on,
                    adv_next=sum(centred(adv_t[d], best[d]) for d in range(D)) / D,
                )
            )
        out.append(row)
    return out


def _hand_transition(data: TensorDict, gamma: float):
    """``(G [b][i], alive [b][i], discount [b], weight [b])`` as Python scalars."""
    G = [[g[0] for g in row] for row in data["next", "agents", "reward"].tolist()]
    alive = [
        [1.0 - float(t[0]) for t in row] for row in data["next", "agents", "terminated"].tolist()
    ]
    steps = data.get("steps_to_next_obs", None)
    steps = [1] * len(G) if steps is None else [s[0] for s in steps.tolist()]
    weight = data.get("priority_weight", None)
    weight = [1.0] * len(G) if weight is None else weight.tolist()
    return G, alive, [gamma**n for n in steps], weight


@pytest.fixture
def hand():
    return SimpleNamespace(
        agents=_hand_agents, transition=_hand_transition, elementwise=_elementwise
    )
