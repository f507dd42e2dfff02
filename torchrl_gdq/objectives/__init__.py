"""Losses: GDQ and the IQL / VDN / QMIX baselines on the same branching dueling agents."""

from torchrl_gdq.objectives.branching_dqn import BranchingDQNLoss
from torchrl_gdq.objectives.common import BranchingQLossBase
from torchrl_gdq.objectives.gdq import GDQLoss
from torchrl_gdq.objectives.mixer_dqn import BranchingMixerDQNLoss

__all__ = ["BranchingDQNLoss", "BranchingMixerDQNLoss", "BranchingQLossBase", "GDQLoss"]
