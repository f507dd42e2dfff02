"""The install works: torchrl's compiled extension loads, the public API imports, docs run."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "torchrl_gdq.modules.actors",
    "torchrl_gdq.modules.dueling",
    "torchrl_gdq.modules.lstm",
    "torchrl_gdq.modules.mixer",
    "torchrl_gdq.objectives.branching_dqn",
    "torchrl_gdq.objectives.gdq",
    "torchrl_gdq.objectives.mixer_dqn",
]


def test_torchrl_extension_loads():
    """Without it every prioritized buffer raises 'SumSegmentTreeFp32 is not available'."""
    import torchrl._torchrl  # noqa: F401
    from torchrl.data import PrioritizedSampler

    sampler = PrioritizedSampler(max_capacity=8, alpha=0.6, beta=0.4)
    assert sampler is not None


def test_public_api():
    import torchrl_gdq

    assert torchrl_gdq.__version__ == "0.1.0"
    for name in (
        "MultiAgentDuelingNet",
        "DuelingQModule",
        "MatmulLSTM",
        "BranchGreedyModule",
        "BranchEGreedyModule",
        "GlobalValueMixer",
        "GDQLoss",
        "BranchingDQNLoss",
        "BranchingMixerDQNLoss",
    ):
        assert hasattr(torchrl_gdq, name), name


@pytest.mark.filterwarnings("ignore:No target network updater")
@pytest.mark.parametrize("module", MODULES)
def test_docstring_examples_run(module):
    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0
