"""benchmarks/estimator_jacobian.py: dV_G,i/dV_j of the estimator's target copy, and its summary."""

import sys
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from estimator_jacobian import estimator_jacobian, summary  # noqa: E402

from torchrl_gdq import (  # noqa: E402
    DuelingQModule,
    GDQLoss,
    GlobalValueMixer,
    MultiAgentDuelingNet,
)


def _loss(n: int = 3) -> GDQLoss:
    torch.manual_seed(0)
    mixer = TensorDictModule(
        GlobalValueMixer(n, per_agent=True, residual=True),
        in_keys=[("agents", "state_value")],
        out_keys=["state_value"],
    )
    return GDQLoss(DuelingQModule(MultiAgentDuelingNet(6, n, 2, 5)), mixer)


def test_jacobian_reads_the_target_estimator():
    loss = _loss()
    values = torch.randn(7, 3, 1)
    # the residual estimator starts as V_G,i = V_i: J = I, whatever the online copy does
    with torch.no_grad():
        loss.global_value_network_params["module", "net", "4", "weight"].normal_()
    torch.testing.assert_close(estimator_jacobian(loss, values), torch.eye(3).expand(7, 3, 3))
    with torch.no_grad():
        loss.target_global_value_network_params["module", "net", "4", "weight"].normal_()
    jac = estimator_jacobian(loss, values)
    net = loss.global_value_network
    with loss.target_global_value_network_params.to_module(net):
        for p in range(7):
            by_autograd = torch.autograd.functional.jacobian(
                lambda v: net.module(v.view(1, 3, 1)).reshape(-1), values[p, :, 0]
            )
            torch.testing.assert_close(jac[p], by_autograd)
    assert not torch.allclose(jac, torch.eye(3).expand(7, 3, 3))


def test_summary_by_hand():
    jac = torch.tensor([[[1.0, 0.2], [-0.1, 0.8]], [[0.9, -0.2], [0.3, 1.1]]])
    s = summary(jac)
    assert abs(s["own"] - 0.95) < 1e-6
    assert abs(s["others_abs"] - 0.2) < 1e-6 and abs(s["others_signed"] - 0.05) < 1e-6
    assert abs(s["others_abs_sum"] - 0.2) < 1e-6
    assert abs(s["row_norm_median"] - 1.1) < 1e-6  # rows: 1.2, 0.9, 1.1, 1.4
