"""How noisy each kind of robot target is, at one trained network: GDQ's, with the baseline, IQL's.

A robot's Q-network reads its own observation only, so the best bootstrap it can use is a
function of its own next observation: IQL's ``V_i(s')``. GDQ's ``V_G,i' = f_c'(V_1' .. V_N')``
adds what the other robots' values say, which the robot's own observation cannot predict:
for its regression, that part can be noise. The baseline (``GDQLoss(estimator_baseline=True)``)
subtracts the estimator's offset at ``s`` (``docs/gdq-stability.md`` section 21).

For each saved GDQ run this loads the trained networks, collects fresh n-step transitions with
the run's own exploration (its final epsilon), and evaluates the robots' TD errors
``y_i - mean_d Q_i^d(s, a_d)`` on the same samples under three targets, without any update:

- ``gdq``: ``w = 1``, the paper's target (``V_G,i'`` replaces ``V_i'``);
- ``baseline``: the same, less ``V_G,i(s) - V_i(s)``;
- ``own``: ``w = 0``, IQL's target (``V_i'`` of the robot's own target network).

It prints the mean |TD| and the RMS TD of each (smaller is a less noisy target for the same
network), and the estimator's weight on the others (a linear others-only estimator)::

    python benchmarks/target_noise.py runs/ablation16-shared/fit-action-shared/gdq-n4-s0 \
        runs/ablation15-epyc/fit-action/gdq-n4-s7
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import torch

from torchrl_gdq.train.checkpoint import load_checkpoint
from torchrl_gdq.train.config import saved_config
from torchrl_gdq.train.trainer import Trainer

TARGETS = {"gdq": (1.0, False), "baseline": (1.0, True), "own": (0.0, False)}  # (w, baseline)


def collect(trainer: Trainer, frames: int) -> None:
    """Fill the trainer's (empty) replay buffer with ``frames`` env steps of its policy."""
    seen = 0
    for batch in trainer.collector:
        seen += batch.numel()
        transitions = trainer.nstep(batch)
        if transitions.shape[0]:
            trainer.buffer.extend(transitions)
        if seen >= frames:
            return


@torch.no_grad()
def td_by_target(trainer: Trainer, frames: int, batches: int) -> dict[str, tuple[float, float]]:
    """``{target: (mean |TD|, RMS TD)}`` of the robots on ``batches`` replay samples of
    ``frames`` fresh env steps; the loss's own settings are restored afterwards."""
    collect(trainer, frames)
    loss = trainer.loss_module
    saved = (loss.loss_function, loss.use_prioritized_weights)
    saved += (loss.global_value_weight, loss.estimator_baseline)
    loss.loss_function, loss.use_prioritized_weights = "l2", False
    sums = {name: torch.zeros(2) for name in TARGETS}
    try:
        for _ in range(batches):
            sample = trainer.buffer.sample()
            for name, (w, baseline) in TARGETS.items():
                loss.global_value_weight, loss.estimator_baseline = w, baseline
                out = loss(sample)  # l2: loss_agents is the mean squared TD
                sums[name] += torch.stack([out["agent_td_abs_mean"], out["loss_agents"]])
    finally:
        loss.loss_function, loss.use_prioritized_weights = saved[:2]
        loss.global_value_weight, loss.estimator_baseline = saved[2:]
    return {
        name: (s[0].item() / batches, (s[1] / batches).sqrt().item()) for name, s in sums.items()
    }


def target_noise(run: str | Path, frames: int, batches: int, batch_size: int) -> dict:
    """:func:`td_by_target` of a saved GDQ run, its config and its estimator's parameters."""
    state, _ = load_checkpoint(run)
    cfg = saved_config(state["config"])
    if cfg.algo.name != "gdq":
        raise SystemExit(f"{run}: a {cfg.algo.name} run has no estimator; give GDQ runs.")
    replay = dataclasses.replace(cfg.replay, batch_size=batch_size, prioritized=False)
    cfg = dataclasses.replace(cfg, replay=replay, threads=1)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, tmp)
        trainer.loss_module.load_state_dict(state["loss_module"])
        trainer.explorer.load_state_dict(state["explorer"])
        td = td_by_target(trainer, frames, batches)
        trainer.collector.shutdown()
    params = trainer.loss_module.global_value_network_params.items(True, True)
    return {"cfg": cfg, "td": td, "estimator": {k[-1]: v.flatten().tolist() for k, v in params}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("runs", nargs="+", help="GDQ run folders (or ckpt-* folders)")
    p.add_argument("--frames", type=int, default=20_000, help="env steps collected per run")
    p.add_argument("--batches", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=1024)
    args = p.parse_args()
    torch.set_num_threads(1)
    cols = " | ".join(f"{k} mean abs TD | {k} RMS TD" for k in TARGETS)
    print(f"| run | reward sharing | {cols} | estimator weight, bias |")
    print("|---|---|" + "---|" * (2 * len(TARGETS) + 1))
    for run in args.runs:
        r = target_noise(run, args.frames, args.batches, args.batch_size)
        tds = " | ".join(f"{a:.3f} | {b:.3f}" for a, b in r["td"].values())
        est = ", ".join(f"{v[0]:+.3f}" for v in r["estimator"].values() if len(v) == 1)
        name = f"{Path(run).parent.name}/{Path(run).name}"
        print(f"| {name} | {r['cfg'].env.reward_sharing} | {tds} | {est or '-'} |")


if __name__ == "__main__":
    main()
