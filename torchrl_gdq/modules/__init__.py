"""Networks and action selection: dueling branching Q-nets, the global value mixer, actors."""

from torchrl_gdq.modules.actors import BranchEGreedyModule, BranchGreedyModule
from torchrl_gdq.modules.dueling import DuelingQModule, MultiAgentDuelingNet
from torchrl_gdq.modules.lstm import MatmulLSTM
from torchrl_gdq.modules.mixer import GlobalValueMixer

__all__ = [
    "BranchEGreedyModule",
    "BranchGreedyModule",
    "DuelingQModule",
    "GlobalValueMixer",
    "MatmulLSTM",
    "MultiAgentDuelingNet",
]
