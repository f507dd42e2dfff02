"""Cost of one optimisation step: GDQ vs torchrl's QMixerLoss (VDN, QMIX) vs independent DQN.

One step = sample a batch from a real ``TensorDictPrioritizedReplayBuffer``, loss forward,
backward, ``Adam.step``, ``update_tensordict_priority``. Every algorithm uses the same agent
network and the same data; the steps are interleaved (A B C ... A B C ..., rotating the order)
and the medians reported, since the machine is shared. One table per network (``--nets``),
each ``MultiAgentDuelingNet`` with 35 inputs, D=2 branches of K=5 and independent parameters
per agent:

- ``training``: the navigation default that ``make_qnet`` builds (2x128 ReLU core, one hidden
  layer of 64 in each V / A stream);
- ``particle``: the particle tasks' (2x64 tanh core, linear heads).

Beside each step time is its arithmetic floor: the multiply-adds of the step counted from the
layer shapes (``floor_macs``), times 2 FLOPs, over this machine's matmul rate measured in the
same run (``MatmulProbe``: the median over the interleaved blocks of 10 ``torch.bmm``
``[N, 256, 128] x [N, 128, 128]`` at the chosen thread count); ``step / floor`` is how far the
step is from pure matmul work.

    python benchmarks/update_cost.py --quick            # both networks
    python benchmarks/update_cost.py --nets particle --threads 2 --agents 8 16

Cost on 2 cores: about 30 s with ``--quick --agents 8`` (both networks); scaled from it, about
1.5 min with ``--quick`` and 6 min with the defaults (25 blocks x 5 steps per algorithm,
N = 2, 4, 8 and 16, both networks).

Adam is ``fused=True`` for every algorithm (the per-tensor loop of the default CPU Adam
penalises the losses with more parameter tensors, here GDQ's estimator). torchrl's
``QMixerLoss`` scores one categorical action per agent, so for it the branching net
is wrapped to expose the joint action ``a_ang * K + a_lin`` with utility
``mean_d Q^d(s, a_d)`` (and ``mean_d max_a Q^d`` as its greedy value): the same utility that
our ``BranchingMixerDQNLoss`` mixes (rows ``vdn``/``qmix``). torchrl's loss has no double Q,
so it runs two agent passes per step where GDQ/IQL/ours with ``delay_value=True`` run three.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import time
import warnings

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
from torchrl.modules.models.multiagent import QMixer, VDNMixer
from torchrl.objectives.multiagent import QMixerLoss

from torchrl_gdq import (
    BranchingDQNLoss,
    BranchingMixerDQNLoss,
    DuelingQModule,
    GDQLoss,
    GlobalValueMixer,
    MultiAgentDuelingNet,
    OthersMeanMixer,
)
from torchrl_gdq.bench.sweep import cpu_model

F, D, K, CAPACITY = 35, 2, 5, 4096
LOCAL = ("agents", "chosen_action_value")
# MultiAgentDuelingNet keyword arguments of each network
NETS: dict[str, dict] = {
    "training": dict(num_cells=(128, 128), activation_class=nn.ReLU, head_cells=(64,)),
    "particle": dict(num_cells=(64, 64), activation_class=nn.Tanh, head_cells=()),
}


class JointUtility(TensorDictModuleBase):
    """For torchrl's QMixerLoss: joint action values ``[*B, N, K**2]`` and the greedy value."""

    in_keys = [("agents", "action_value")]
    out_keys = [("agents", "joint_action_value"), LOCAL]

    def forward(self, td):
        q = td.get(("agents", "action_value"))  # [*B, N, 2, K]
        joint = (q[..., 0, :, None] + q[..., 1, None, :]).flatten(-2) / 2
        td.set(("agents", "joint_action_value"), joint)
        td.set(LOCAL, q.amax(-1).mean(-1, keepdim=True))
        return td


def make_data(n_agents: int, state_dim: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    size = (CAPACITY, n_agents)
    action = torch.randint(K, (*size, D), generator=g)
    term = torch.rand(*size, 1, generator=g) < 0.05
    reward = torch.randn(*size, 1, generator=g)
    return TensorDict(
        {
            ("agents", "observation"): torch.randn(*size, F, generator=g),
            ("agents", "action"): action,
            ("agents", "joint_action"): action[..., :1] * K + action[..., 1:],
            "state": torch.randn(CAPACITY, state_dim, generator=g),
            "steps_to_next_obs": torch.randint(1, 4, (CAPACITY, 1), generator=g),
            ("next", "agents", "observation"): torch.randn(*size, F, generator=g),
            ("next", "agents", "reward"): reward,
            ("next", "agents", "terminated"): term,
            ("next", "agents", "done"): term.clone(),
            ("next", "state"): torch.randn(CAPACITY, state_dim, generator=g),
            ("next", "reward"): reward.sum(-2),
            ("next", "terminated"): term.all(-2),
            ("next", "done"): term.all(-2),
        },
        [CAPACITY],
    )


def agent_net(n_agents: int, net: str) -> DuelingQModule:
    torch.manual_seed(0)  # identical initial agent networks for every algorithm
    return DuelingQModule(MultiAgentDuelingNet(F, n_agents, D, K, **NETS[net]))


def mixer_module(n_agents: int, mixer: str, state_dim: int) -> TensorDictModule:
    if mixer == "vdn":
        module, in_keys = VDNMixer(n_agents, device="cpu"), [LOCAL]
    else:
        module = QMixer(
            state_shape=(state_dim,), mixing_embed_dim=32, n_agents=n_agents, device="cpu"
        )
        in_keys = [LOCAL, "state"]
    return TensorDictModule(module, in_keys=in_keys, out_keys=["chosen_action_value"])


def estimator(name: str, n_agents: int) -> nn.Module:
    """GDQ's estimator of ``name``: the navigation default's or the paper's."""
    if name == "gdq":  # the navigation default: V_G,i = V_i + w mean_{j != i} V_j + b
        return OthersMeanMixer(n_agents)
    # the paper's: an MLP (two layers of 64) over all V_j
    return GlobalValueMixer(n_agents, per_agent="-joint" not in name)


def build(name: str, n_agents: int, state_dim: int, net: str):
    if name.startswith("gdq"):
        fit, branch_loss = ("action", "mean") if name == "gdq" else ("state", "each")
        return GDQLoss(
            agent_net(n_agents, net),
            TensorDictModule(
                estimator(name, n_agents),
                in_keys=[("agents", "state_value")],
                out_keys=["state_value"],
            ),
            estimator_fit=fit,
            branch_loss=branch_loss,
            delay_value=not name.endswith("-nodelay"),
        )
    if name.startswith("iql"):
        return BranchingDQNLoss(
            agent_net(n_agents, net), branch_loss="mean" if name == "iql-mean" else "each"
        )
    if name.startswith("torchrl-"):
        local = TensorDictSequential(agent_net(n_agents, net), JointUtility())
        mixer = mixer_module(n_agents, name.split("-")[1], state_dim)
        loss = QMixerLoss(local, mixer, action_space="categorical")
        loss.set_keys(
            action=("agents", "joint_action"), action_value=("agents", "joint_action_value")
        )
        loss.make_value_estimator(gamma=0.99)
        return loss
    return BranchingMixerDQNLoss(agent_net(n_agents, net), mixer_module(n_agents, name, state_dim))


# what each algorithm runs, and its agent-net forward passes per step: online at s (with
# gradient) and target at s', plus online at s' for the double-Q argmax
ALGORITHMS: dict[str, tuple[str, int]] = {
    "gdq": ("GDQLoss + OthersMeanMixer, action fit, branches' mean (algo=gdq)", 3),
    "gdq_paper": ("GDQLoss + GlobalValueMixer(per_agent=True), state fit (algo=gdq_paper)", 3),
    "gdq_paper-joint": ("GDQLoss + GlobalValueMixer, one joint V_G", 3),
    "gdq_paper-joint-nodelay": ("the same with delay_value=False (no robot target net)", 2),
    "torchrl-vdn": ("torchrl QMixerLoss + VDNMixer (no double Q)", 2),
    "torchrl-qmix": ("torchrl QMixerLoss + QMixer (no double Q)", 2),
    "iql": ("BranchingDQNLoss, independent double DQN, every branch fitted", 3),
    "iql-mean": ("BranchingDQNLoss(branch_loss='mean')", 3),
    "vdn": ("BranchingMixerDQNLoss + VDNMixer (double Q, per-robot masking)", 3),
    "qmix": ("BranchingMixerDQNLoss + QMixer (double Q, per-robot masking)", 3),
}
# (numerator, denominator) of the ratio columns
RATIOS = [
    ("gdq", "iql-mean"),
    ("gdq", "torchrl-vdn"),
    ("gdq_paper", "iql"),
    ("gdq_paper", "torchrl-vdn"),
    ("gdq_paper-joint", "torchrl-vdn"),
    ("gdq_paper-joint", "torchrl-qmix"),
    ("gdq_paper-joint-nodelay", "torchrl-vdn"),
    ("gdq_paper-joint-nodelay", "torchrl-qmix"),
    ("gdq_paper-joint", "vdn"),
    ("gdq_paper-joint", "qmix"),
]


def agent_layer_macs(net: str) -> list[int]:
    """Multiply-adds per agent row of each layer of ``NETS[net]``, the first layer first."""
    kw = NETS[net]
    macs, width = [], F
    for cells in kw["num_cells"]:
        macs.append(width * cells)
        width = cells
    if not kw["head_cells"]:
        return [*macs, width * (1 + D * K)]  # V and the D advantage heads in one layer
    for cells in kw["head_cells"]:  # 1 + D streams, each its own hidden layers
        macs.append((1 + D) * width * cells)
        width = cells
    return [*macs, width * 1, D * width * K]  # the value and the advantage outputs


def mixer_macs(name: str, n_agents: int, state_dim: int) -> int:
    """Multiply-adds per batch row of one forward pass of the algorithm's mixer or estimator:
    its linear layers, and for QMIX its hypernetworks and the two mixing ``bmm``."""
    if name.startswith("gdq"):
        module = estimator(name, n_agents)
    elif name.endswith("qmix"):
        module = mixer_module(n_agents, "qmix", state_dim).module
    else:
        return 0  # IQL has none; VDN sums
    linear = sum(
        m.in_features * m.out_features for m in module.modules() if isinstance(m, nn.Linear)
    )
    mixing = (n_agents + 1) * module.embed_dim if isinstance(module, QMixer) else 0
    return linear + mixing


def floor_macs(name: str, net: str, n_agents: int, batch: int, state_dim: int) -> int:
    """Multiply-adds of one step of ``name``: ``passes`` agent-net forwards over ``batch x N``
    rows, the backward of the one with gradient (weight gradients of every layer, input
    gradients of every layer but the first), and the mixer's forwards at s and s' with a
    backward counted as twice its forward."""
    layers = agent_layer_macs(net)
    passes = ALGORITHMS[name][1]
    agent = batch * n_agents * (passes * sum(layers) + 2 * sum(layers) - layers[0])
    return agent + 4 * batch * mixer_macs(name, n_agents, state_dim)


class MatmulProbe:
    """``calls`` of ``torch.bmm`` ``[N, 256, 128] x [N, 128, 128]``: the rate the floors use,
    timed in the same interleaved blocks as the steps."""

    def __init__(self, n_agents: int, calls: int = 10):
        self.a, self.b = torch.randn(n_agents, 256, 128), torch.randn(n_agents, 128, 128)
        self.out = torch.empty(n_agents, 256, 128)
        self.calls = calls
        self.flops = 2 * calls * n_agents * 256 * 128 * 128

    def step(self) -> None:
        for _ in range(self.calls):
            torch.bmm(self.a, self.b, out=self.out)


class Runner:
    """One algorithm: its loss, optimiser and prioritized buffer (filled with the same data)."""

    def __init__(self, name: str, net: str, n_agents: int, batch: int, data: TensorDict):
        self.loss = build(name, n_agents, data["state"].shape[-1], net)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=1e-3, fused=True)
        self.rb = TensorDictPrioritizedReplayBuffer(
            alpha=0.6, beta=0.4, storage=LazyTensorStorage(CAPACITY), batch_size=batch
        )
        self.rb.extend(data.clone())

    def step(self) -> None:
        sample = self.rb.sample()
        out = self.loss(sample)
        total = sum(v for k, v in out.items() if k.startswith("loss"))
        self.optim.zero_grad(set_to_none=True)
        total.backward()
        self.optim.step()
        self.rb.update_tensordict_priority(sample)


def measure(
    net: str, n_agents: int, batch: int, reps: int, block: int, warmup: int
) -> tuple[dict[str, float], float]:
    """Median ms per step of every algorithm, and the matmul rate (FLOP/s) of the same blocks."""
    data = make_data(n_agents, state_dim=40 * n_agents)
    runners: dict = {name: Runner(name, net, n_agents, batch, data) for name in ALGORITHMS}
    runners["bmm"] = probe = MatmulProbe(n_agents)
    for runner in runners.values():
        for _ in range(warmup):
            runner.step()
    times: dict[str, list[float]] = {name: [] for name in runners}
    names = list(runners)
    for rep in range(reps):
        order = names[rep % len(names) :] + names[: rep % len(names)]  # rotate: no position bias
        for name in order:
            start = time.perf_counter()
            for _ in range(block):
                runners[name].step()
            times[name].append((time.perf_counter() - start) / block)
    ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    return ms, probe.flops / (ms.pop("bmm") / 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="9 blocks x 3 steps, not 25 x 5")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 or 2)")
    parser.add_argument("--agents", type=int, nargs="+", default=[2, 4, 8, 16])
    parser.add_argument("--nets", nargs="+", choices=list(NETS), default=list(NETS))
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--json", help="also write the medians, floors and rates to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="No target network updater")
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    reps, block, warmup = (9, 3, 3) if args.quick else (25, 5, 10)

    print(
        f"{cpu_model()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; "
        f"torch {torch.__version__}, threads={torch.get_num_threads()}, batch={args.batch}, "
        f"Adam(fused=True); {reps} interleaved blocks of {block} steps per algorithm; medians"
    )
    for name, (label, passes) in ALGORITHMS.items():
        print(f"  {name}: {label}: {passes} agent passes")
    results: dict[str, dict[int, dict]] = {}
    for net in (n for n in NETS if n in args.nets):
        kw = NETS[net]
        print(
            f"\n## {net} network: {F} inputs, core {'x'.join(map(str, kw['num_cells']))} "
            f"{kw['activation_class'].__name__}, streams {list(kw['head_cells']) or 'linear'}\n"
            "each algorithm: ms/step (arithmetic floor in ms, step / floor); bmm GFLOP/s: the "
            "rate the floors use\n"
        )
        header = "| N | bmm GFLOP/s | " + " | ".join(
            [*ALGORITHMS, *(f"{a} / {b}" for a, b in RATIOS)]
        )
        print(header + " |")
        print("|" + "---|" * (header.count("|")))
        results[net] = {}
        for n in args.agents:
            ms, rate = measure(net, n, args.batch, reps, block, warmup)
            floor = {
                a: 1e3 * 2 * floor_macs(a, net, n, args.batch, 40 * n) / rate for a in ALGORITHMS
            }
            results[net][n] = {"ms": ms, "floor_ms": floor, "bmm_flops_per_s": rate}
            cells = [f"{ms[a]:.2f} ({floor[a]:.2f}, {ms[a] / floor[a]:.1f}x)" for a in ALGORITHMS]
            ratios = [f"{ms[a] / ms[b]:.2f}x" for a, b in RATIOS]
            print(f"| {n} | {rate / 1e9:.1f} | " + " | ".join(cells + ratios) + " |", flush=True)
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "batch": args.batch, "nets": results}, f, indent=1)


if __name__ == "__main__":
    main()
