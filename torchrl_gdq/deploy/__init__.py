"""From simulation to a robot: exported policies, their contract, and the ROS 2 adapter."""

from torchrl_gdq.deploy.contract import CONTROL_PERIOD_S, PolicyContract
from torchrl_gdq.deploy.export import ExportedPolicy, ExportError, GreedyPolicy, export_policy
from torchrl_gdq.deploy.window import ObservationWindow

__all__ = [
    "CONTROL_PERIOD_S",
    "ExportError",
    "ExportedPolicy",
    "GreedyPolicy",
    "ObservationWindow",
    "PolicyContract",
    "export_policy",
]
