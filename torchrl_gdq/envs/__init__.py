"""Environments: the multi-robot lidar navigation env, its maps, geometry and rendering."""

from torchrl_gdq.envs.compat import NestedResetMixin
from torchrl_gdq.envs.geodesic import PROGRESS_MODES, GeodesicField
from torchrl_gdq.envs.geometry import StaticScene
from torchrl_gdq.envs.lidar import LIDAR_ENCODINGS, Lidar, decode_lidar, encode_lidar, lidar_angles
from torchrl_gdq.envs.maps import Map, MapError
from torchrl_gdq.envs.navigation import MultiRobotNavEnv
from torchrl_gdq.envs.render import render_env, render_frame, save_gif, save_png, save_rollout

__all__ = [
    "GeodesicField",
    "LIDAR_ENCODINGS",
    "Lidar",
    "Map",
    "MapError",
    "MultiRobotNavEnv",
    "NestedResetMixin",
    "PROGRESS_MODES",
    "StaticScene",
    "decode_lidar",
    "encode_lidar",
    "lidar_angles",
    "render_env",
    "render_frame",
    "save_gif",
    "save_png",
    "save_rollout",
]
