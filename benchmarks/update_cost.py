"""Cost of one optimisation step: GDQ vs torchrl's QMixerLoss (VDN, QMIX) vs independent DQN.

One step = sample a batch from a real ``TensorDictPrioritizedReplayBuffer``, loss forward,
backward, ``Adam.step``, ``update_tensordict_priority``. Every algorithm uses the same agent
network (``MultiAgentDuelingNet``: 35 inputs, 2x64 tanh, D=2 branches of K=5, independent
parameters per agent) and the same data; the steps are interleaved (A B C ... A B C ...,
rotating the order) and the medians reported, since the machine is shared.

    python benchmarks/update_cost.py --quick            # about a minute on 2 busy cores
    python benchmarks/update_cost.py --threads 2 --agents 8 16

Cost: about 80 s on 2 cores (25 blocks x 5 steps per algorithm and robot count), about 25 s
with ``--quick``.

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
import platform
import statistics
import time
import warnings

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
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

F, D, K, CAPACITY = 35, 2, 5, 4096
LOCAL = ("agents", "chosen_action_value")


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


def agent_net(n_agents: int) -> DuelingQModule:
    torch.manual_seed(0)  # identical initial agent networks for every algorithm
    return DuelingQModule(MultiAgentDuelingNet(F, n_agents, D, K))


def mixer_module(n_agents: int, mixer: str, state_dim: int) -> TensorDictModule:
    if mixer == "vdn":
        module, in_keys = VDNMixer(n_agents, device="cpu"), [LOCAL]
    else:
        module = QMixer(
            state_shape=(state_dim,), mixing_embed_dim=32, n_agents=n_agents, device="cpu"
        )
        in_keys = [LOCAL, "state"]
    return TensorDictModule(module, in_keys=in_keys, out_keys=["chosen_action_value"])


def build(name: str, n_agents: int, state_dim: int):
    if name.startswith("gdq"):
        if name == "gdq":  # the navigation default: V_G,i = V_i + w mean_{j != i} V_j + b
            estimator, fit, branch_loss = OthersMeanMixer(n_agents), "action", "mean"
        else:  # the paper's: an MLP (two layers of 64) over all V_j
            per_agent = "-joint" not in name
            estimator, fit, branch_loss = (
                GlobalValueMixer(n_agents, per_agent=per_agent),
                "state",
                "each",
            )
        return GDQLoss(
            agent_net(n_agents),
            TensorDictModule(
                estimator, in_keys=[("agents", "state_value")], out_keys=["state_value"]
            ),
            estimator_fit=fit,
            branch_loss=branch_loss,
            delay_value=not name.endswith("-nodelay"),
        )
    if name.startswith("iql"):
        return BranchingDQNLoss(
            agent_net(n_agents), branch_loss="mean" if name == "iql-mean" else "each"
        )
    if name.startswith("torchrl-"):
        local = TensorDictSequential(agent_net(n_agents), JointUtility())
        mixer = mixer_module(n_agents, name.split("-")[1], state_dim)
        loss = QMixerLoss(local, mixer, action_space="categorical")
        loss.set_keys(
            action=("agents", "joint_action"), action_value=("agents", "joint_action_value")
        )
        loss.make_value_estimator(gamma=0.99)
        return loss
    return BranchingMixerDQNLoss(agent_net(n_agents), mixer_module(n_agents, name, state_dim))


ALGORITHMS = {
    "gdq": "GDQLoss + OthersMeanMixer, action fit, branches' mean (algo=gdq): 3 agent passes",
    "gdq_paper": "GDQLoss + GlobalValueMixer(per_agent=True), state fit (algo=gdq_paper): 3 passes",
    "gdq_paper-joint": "GDQLoss + GlobalValueMixer, one joint V_G: 3 agent passes",
    "gdq_paper-joint-nodelay": "the same with delay_value=False (no robot target net): 2 passes",
    "torchrl-vdn": "torchrl QMixerLoss + VDNMixer (no double Q): 2 agent passes",
    "torchrl-qmix": "torchrl QMixerLoss + QMixer (no double Q): 2 agent passes",
    "iql": "BranchingDQNLoss, independent double DQN, every branch fitted: 3 agent passes",
    "iql-mean": "BranchingDQNLoss(branch_loss='mean'): 3 agent passes",
    "vdn": "BranchingMixerDQNLoss + VDNMixer (double Q, per-robot masking): 3 agent passes",
    "qmix": "BranchingMixerDQNLoss + QMixer (double Q, per-robot masking): 3 agent passes",
}
# (numerator, denominator) of the ratio columns
RATIOS = [
    ("gdq", "iql-mean"),
    ("gdq_paper", "iql"),
    ("gdq_paper-joint", "torchrl-vdn"),
    ("gdq_paper-joint", "torchrl-qmix"),
    ("gdq_paper-joint-nodelay", "torchrl-vdn"),
    ("gdq_paper-joint-nodelay", "torchrl-qmix"),
    ("gdq_paper-joint", "vdn"),
    ("gdq_paper-joint", "qmix"),
]


class Runner:
    """One algorithm: its loss, optimiser and prioritized buffer (filled with the same data)."""

    def __init__(self, name: str, n_agents: int, batch: int, data: TensorDict):
        self.loss = build(name, n_agents, data["state"].shape[-1])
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


def measure(n_agents: int, batch: int, reps: int, block: int, warmup: int) -> dict[str, float]:
    data = make_data(n_agents, state_dim=40 * n_agents)
    runners = {name: Runner(name, n_agents, batch, data) for name in ALGORITHMS}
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
    return {name: 1e3 * statistics.median(t) for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (about a minute)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 or 2)")
    parser.add_argument("--agents", type=int, nargs="+", default=[2, 4, 8, 16])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--json", help="also write the medians (ms) to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="No target network updater")
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    reps, block, warmup = (9, 3, 3) if args.quick else (25, 5, 10)

    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
        f"{os.getloadavg()[0]:.2f}; torch {torch.__version__}, threads={torch.get_num_threads()}, "
        f"batch={args.batch}, Adam(fused=True); {reps} interleaved blocks of {block} steps per "
        "algorithm; medians in ms/step"
    )
    for name, label in ALGORITHMS.items():
        print(f"  {name}: {label}")
    header = "| N | " + " | ".join([*ALGORITHMS, *(f"{a} / {b}" for a, b in RATIOS)]) + " |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    results = {}
    for n in args.agents:
        ms = measure(n, args.batch, reps, block, warmup)
        results[n] = ms
        ratios = [ms[a] / ms[b] for a, b in RATIOS]
        print(
            f"| {n} | "
            + " | ".join(f"{ms[a]:.2f}" for a in ALGORITHMS)
            + " | "
            + " | ".join(f"{r:.2f}x" for r in ratios)
            + " |",
            flush=True,
        )
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "batch": args.batch, "ms": results}, f, indent=1)


if __name__ == "__main__":
    main()
