"""GDQ in a hand-written TorchRL loop on cooperative navigation (VMAS ``simple_spread``).

Collector -> n-step (stops at terminal steps) -> prioritized replay -> GDQLoss -> Adam ->
priorities -> SoftUpdate, with every piece in view. The tutorial that walks through it is
docs/tutorials/custom-loop.md.

    python examples/gdq_custom_loop.py            # 3 agents, 40k frames (about a minute)
    python examples/gdq_custom_loop.py --quick    # a few seconds: checks that it runs
"""

import argparse

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
from torchrl.envs import RewardScaling
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate, ValueEstimators

from torchrl_gdq import GDQLoss
from torchrl_gdq.envs.particle import CoopNavMetrics, make_coop_nav_env
from torchrl_gdq.modules import (
    BranchEGreedyModule,
    BranchGreedyModule,
    DuelingQModule,
    GlobalValueMixer,
    MultiAgentDuelingNet,
)
from torchrl_gdq.train.nstep import NStepBuilder

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("--quick", action="store_true", help="a tiny run that only checks the loop")
parser.add_argument("--frames", type=int, default=40_960, help="env steps of all envs together")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
frames = 1_024 if args.quick else args.frames
num_envs, n_agents, gamma, n_step = 32, 3, 0.9, 3  # 25-step episodes: a short horizon
frames_per_batch, batch_size, warmup = 256, 128, 512
torch.manual_seed(args.seed)
torch.set_num_threads(1)

# 1. The env: 32 VMAS worlds in one tensor batch; keys as in docs/keys.md (D=1 branch, K=5).
env = make_coop_nav_env(
    "vmas", num_envs=num_envs, n_agents=n_agents, max_steps=25, seed=args.seed, force_scale=5.0
)
# VMAS's reward is shared and large (-N x the summed landmark distances, about -6 a step):
# scaled by 0.1, the values stay near the networks' initial scale and learning is much faster.
env.append_transform(RewardScaling(loc=0.0, scale=0.1, in_keys=[("agents", "reward")]))
obs_dim = env.full_observation_spec["agents", "observation"].shape[-1]

# 2. Networks: a dueling Q-net per agent (V_i and A_i), greedy on A, epsilon-greedy exploration.
qnet = DuelingQModule(MultiAgentDuelingNet(obs_dim, n_agents, action_branches=1, action_choices=5))
explore = BranchEGreedyModule(5, eps_init=1.0, eps_end=0.05, annealing_num_steps=frames // 2)
policy = TensorDictSequential(qnet, BranchGreedyModule(), explore)

# 3. The paper's joint state-value estimator f_c (one team value: the task's reward is shared)
# and the GDQ loss; it makes the target copies itself (delay_value=True), gamma as torchrl's.
estimator = TensorDictModule(
    GlobalValueMixer(n_agents), in_keys=[("agents", "state_value")], out_keys=["state_value"]
)
loss_module = GDQLoss(qnet, estimator, loss_function="smooth_l1")
loss_module.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
target_updater = SoftUpdate(loss_module, tau=0.01)  # agent and estimator target nets
optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-3)

# 4. Data: collector batches [num_envs, T] -> n-step transitions -> prioritized replay.
collector = Collector(
    env,
    policy,
    frames_per_batch=frames_per_batch,
    total_frames=frames,
    auto_register_policy_transforms=False,  # the policy needs no extra env transform
)
nstep = NStepBuilder(n_step, gamma, obs_keys=[("agents", "observation")])
buffer = TensorDictPrioritizedReplayBuffer(
    alpha=0.6,
    beta=0.4,
    storage=LazyTensorStorage(100_000),
    batch_size=batch_size,
    priority_key="td_error",  # GDQLoss writes one priority per transition here
)


def greedy_eval(steps: int = 100) -> str:
    """The paper's Fig. 3 metrics for the greedy policy (no exploration), over `steps` steps."""
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(steps, policy, break_when_any_done=False)
    m = CoopNavMetrics().update(rollout).compute()
    return (
        f"episode reward (scaled) {m['episode_reward']:.1f}, landmark distance "
        f"{m['landmark_distance']:.3f}, collision steps {m['collision_percentage']:.1f} %"
    )


print(f"greedy, before training: {greedy_eval()}")
collected = 0
for i, batch in enumerate(collector):
    collected += batch.numel()
    explore.step(batch.numel())  # anneal epsilon by the frames just collected
    buffer.extend(nstep(batch))  # windows never bootstrap across a robot's terminal step
    if len(buffer) < warmup:
        continue
    for _ in range(4):  # updates per collected batch
        sample = buffer.sample()
        out = loss_module(sample)  # writes sample["td_error"] [batch, 1]
        loss = out["loss"]  # loss_agents + loss_global: no gradient crosses between them
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 10.0)
        optimizer.step()
        buffer.update_tensordict_priority(sample)
        target_updater.step()
    collector.update_policy_weights_()  # a no-op here (same process); needed with workers
    if i % 20 == 0 or collected >= frames:
        print(
            f"frames {collected:6d}  eps {float(explore.eps):.2f}  "
            f"loss_agents {out['loss_agents'].item():.4f}  loss_global {out['loss_global'].item():.4f}  "
            f"V_i {out['agent_value_mean'].item():+.2f}  V_G {out['global_value_mean'].item():+.2f}"
        )
collector.shutdown()
print(f"greedy, after training:  {greedy_eval()}")
