"""benchmarks/target_noise.py: the robots' TD errors under GDQ's, the baseline's and IQL's targets."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from target_noise import td_by_target  # noqa: E402

from torchrl_gdq.train import load_config  # noqa: E402
from torchrl_gdq.train.trainer import Trainer  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

SMALL = [
    "env.n_robots=2",
    "env.num_envs=2",
    "model.num_cells=[8]",
    "frames_per_batch=32",
    "replay.batch_size=64",
    "replay.prioritized=false",
    "algo.n_step=3",
    "logging.progress=false",
]


def _set_estimator(loss, weight: float, bias: float) -> None:
    """The linear others-only estimator: V_G,i = V_i + weight * mean_{j != i} V_j + bias."""
    for params in (loss.global_value_network_params, loss.target_global_value_network_params):
        params["module", "net", "0", "weight"].data.fill_(weight)
        params["module", "net", "0", "bias"].data.fill_(bias)


def test_the_three_targets_agree_without_an_offset_and_part_with_one(tmp_path):
    trainer = Trainer(load_config(overrides=SMALL), tmp_path / "a")
    loss = trainer.loss_module
    _set_estimator(loss, 0.0, 0.0)  # V_G,i = V_i: the same target three times
    td = td_by_target(trainer, frames=256, batches=2)
    assert set(td) == {"gdq", "baseline", "own"}
    for name in ("baseline", "own"):
        assert td[name] == pytest.approx(td["gdq"], rel=1e-5), name
    _set_estimator(loss, 0.8, 0.5)
    td = td_by_target(trainer, frames=64, batches=2)
    assert td["gdq"][1] != pytest.approx(td["own"][1], rel=1e-3)
    # a constant offset b enters gdq's target as gamma^n (1 - t) b and leaves the baseline's as
    # (gamma^n (1 - t) - 1) b: with weight 0 the two differ, and neither is IQL's
    _set_estimator(loss, 0.0, 0.5)
    td = td_by_target(trainer, frames=64, batches=2)
    assert len({round(v[1], 5) for v in td.values()}) == 3
    # the loss's own settings are back
    assert (loss.global_value_weight, loss.estimator_baseline) == (1.0, False)
    assert loss.loss_function == "smooth_l1" and loss.use_prioritized_weights == "auto"
    trainer.collector.shutdown()
