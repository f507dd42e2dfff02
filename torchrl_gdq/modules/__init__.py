"""Networks and action selection: dueling branching Q-nets, GDQ's state-value estimators, actors."""

from torchrl_gdq.modules.actors import BranchEGreedyModule, BranchGreedyModule
from torchrl_gdq.modules.dueling import DuelingHead, DuelingQModule, MultiAgentDuelingNet
from torchrl_gdq.modules.lstm import MatmulLSTM
from torchrl_gdq.modules.mixer import GlobalValueMixer, OthersMeanMixer

__all__ = [
    "BranchEGreedyModule",
    "BranchGreedyModule",
    "DuelingHead",
    "DuelingQModule",
    "GlobalValueMixer",
    "MatmulLSTM",
    "MultiAgentDuelingNet",
    "OthersMeanMixer",
]
