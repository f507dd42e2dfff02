"""torchrl_gdq: multi-agent Global Dueling Q-learning (GDQ) as a TorchRL extension."""

__version__ = "0.1.0"

from torchrl_gdq.modules import (  # noqa: E402
    BranchEGreedyModule,
    BranchGreedyModule,
    DuelingHead,
    DuelingQModule,
    GlobalValueMixer,
    MatmulLSTM,
    MultiAgentDuelingNet,
    OthersMeanMixer,
)
from torchrl_gdq.objectives import (  # noqa: E402
    BranchingDQNLoss,
    BranchingMixerDQNLoss,
    GDQLoss,
)

__all__ = [
    "BranchEGreedyModule",
    "BranchGreedyModule",
    "BranchingDQNLoss",
    "BranchingMixerDQNLoss",
    "DuelingHead",
    "DuelingQModule",
    "GDQLoss",
    "GlobalValueMixer",
    "MatmulLSTM",
    "MultiAgentDuelingNet",
    "OthersMeanMixer",
    "__version__",
]
