"""Export a trained navigation policy to ONNX or TorchScript, and run the exported file.

Execution is decentralised for every algorithm (GDQ, QMIX, VDN, IQL): the exported policy is
the robots' agent network alone, greedy per branch, as :func:`~torchrl_gdq.train.evaluate.load_policy`
runs it. A file holds one robot's network (``robot=i``) or the team's (``[B, N, ...]`` in, one
network per robot). Every file is loaded again after writing and its actions checked against the
torch policy on observations of a rollout; a file that disagrees is refused.

The file's metadata (ONNX ``metadata_props``, TorchScript extra files) holds the
:class:`~torchrl_gdq.deploy.contract.PolicyContract` (``torchrl_gdq.contract``: lidar layout,
encoding, action table, observation layout) and the training config (``torchrl_gdq.config``).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torchrl_gdq.deploy.contract import PolicyContract

__all__ = ["ExportError", "ExportedPolicy", "GreedyPolicy", "export_policy", "FORMATS"]

FORMATS = ("onnx", "torchscript")
_SUFFIX = {"onnx": ".onnx", "torchscript": ".pt"}
_CONTRACT_KEY = "torchrl_gdq.contract"
_CONFIG_KEY = "torchrl_gdq.config"
_JIT_DEPRECATED = r"`torch\.jit\.\w+` is deprecated"


class ExportError(RuntimeError):
    """An export that cannot be made, or a written file whose actions differ from torch's."""


class GreedyPolicy(nn.Module):
    """The greedy policy of one robot or of the team, as plain torch modules.

    ``forward(observation)`` takes ``[B, 35]`` (one robot) or ``[B, N, 35]`` (team), with a
    window dimension ``W`` before the features for a windowed core, and returns
    ``(action int64 [B, (N,) D], velocity float32 [B, (N,) 2])``: the per-branch argmax of the
    advantage, and its (linear m/s, angular rad/s).

    Args:
        net: the trained :class:`~torchrl_gdq.modules.MultiAgentDuelingNet`.
        contract: the table of velocities and the layout.
        robot: the robot whose network is kept (``None``: every robot's).
    """

    def __init__(self, net: nn.Module, contract: PolicyContract, robot: int | None = None):
        super().__init__()
        if robot is not None and not 0 <= robot < net.n_agents:
            raise ExportError(
                f"robot={robot} does not exist: the policy has {net.n_agents} robots, "
                f"expected 0..{net.n_agents - 1}"
            )
        robots = range(net.n_agents) if robot is None else [robot]
        self.team = robot is None
        self.nets = nn.ModuleList(_agent_net(net, i) for i in robots)
        self.stacked = net.frames > 1
        self.branches, self.choices = net.action_branches, net.action_choices
        self.flat = contract.flat_actions
        self.register_buffer("linear_table", torch.tensor(contract.linear_velocities))
        self.register_buffer("angular_table", torch.tensor(contract.angular_velocities))

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        per_robot = observation.unbind(1) if self.team else (observation,)
        outs = []
        for net, x in zip(self.nets, per_robot, strict=True):
            outs.append(net(x.flatten(-2) if self.stacked else x))
        out = torch.stack(outs, 1) if self.team else outs[0]
        advantage = out[..., 1:].unflatten(-1, (self.branches, self.choices))
        action = advantage.argmax(-1)
        if self.flat:
            ang, lin = (
                action[..., 0] // self.linear_table.shape[0],
                action[..., 0] % self.linear_table.shape[0],
            )
        else:
            ang, lin = action[..., 0], action[..., 1]
        velocity = torch.stack((self.linear_table[lin], self.angular_table[ang]), -1)
        return action, velocity


def _agent_net(net: nn.Module, robot: int) -> nn.Module:
    """Robot ``robot``'s network as a plain module (its slice of the stacked parameters)."""
    single = net._build_single_net(device="cpu")
    params = net.params if net.share_params else net.params[robot]
    state = {k: v.detach().cpu().clone() for k, v in params.flatten_keys(".").items()}
    single.load_state_dict(state)
    return single.eval()


def export_policy(
    run_dir: str | Path,
    format: str = "onnx",
    out: str | Path | None = None,
    robot: int | None = None,
    *,
    check_steps: int = 64,
) -> Path:
    """Write the greedy policy of a trained navigation run as a standalone file.

    What ``torchrl-gdq export RUN_DIR --format onnx|torchscript [--out FILE] [--robot I]`` runs.
    ONNX is written by ``torch.onnx.export(..., dynamo=True)``; the file is then loaded
    (onnxruntime, ``torch.jit.load``) and its actions compared with the torch policy's on the
    observations of a ``check_steps``-step greedy rollout on the training map.

    Args:
        run_dir: a run folder or a ``ckpt-*`` folder.
        format: ``"onnx"`` or ``"torchscript"``.
        out: the file to write (default: ``RUN_DIR/policy[-robotI].onnx`` or ``.pt``).
        robot: export robot ``robot``'s network alone (input ``[B, (W,) 35]``); ``None``: the
            team (input ``[B, N, (W,) 35]``).
        check_steps: rollout steps whose observations check the written file.

    Returns:
        the path written.

    Raises:
        ExportError: not a navigation run, an unknown format or robot, or a written file whose
            actions differ from the torch policy's (the file is deleted).
    """
    from torchrl_gdq.train import builders
    from torchrl_gdq.train.config import config_to_dict
    from torchrl_gdq.train.evaluate import load_trained

    if format not in FORMATS:
        raise ExportError(f"format={format!r} is not supported: expected one of {FORMATS}")
    cfg, qnet, _ = load_trained(run_dir, device="cpu")
    if cfg.env.name != "navigation":
        raise ExportError(
            f"env.name={cfg.env.name!r}: export writes navigation policies (a robot's lidar, "
            "goal and velocities); expected env.name='navigation'"
        )
    env = builders.make_env(cfg, train=True, num_envs=4, seed=cfg.seed)
    window = cfg.env.history if cfg.model.core != "mlp" else 1
    contract = PolicyContract.from_env(env, core=cfg.model.core, window=window, robot=robot)
    module = GreedyPolicy(qnet.module, contract, robot).eval()
    observations, actions = rollout_observations(env, builders.make_policy(qnet, None), check_steps)
    if robot is not None:
        observations, actions = observations[:, robot], actions[:, robot]
    if out is None:
        stem = "policy" if robot is None else f"policy-robot{robot}"
        base = Path(run_dir)
        base = base.parent if base.name.startswith("ckpt-") else base
        out = base / (stem + _SUFFIX[format])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    metadata = {
        _CONTRACT_KEY: contract.to_json(),
        _CONFIG_KEY: json.dumps(config_to_dict(cfg), sort_keys=True),
    }
    tmp = out.with_name(out.name + ".tmp")
    try:
        with torch.no_grad():
            if format == "onnx":
                _write_onnx(module, observations[:8], tmp, metadata)
            else:
                _write_torchscript(module, observations[:8], tmp, metadata)
        exported = ExportedPolicy(tmp, backend=format)
        got, _ = exported(observations.numpy())
        mismatch = int((got != actions.numpy()).any(-1).sum())
        if mismatch:
            raise ExportError(
                f"the written {format} file chose other actions than the torch policy for "
                f"{mismatch} of {len(got)} observations: nothing was written to {out}"
            )
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


@torch.no_grad()
def rollout_observations(
    env: Any, policy: nn.Module, steps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The observations a greedy ``policy`` meets in ``steps`` steps of ``env``, and its actions.

    Returns:
        ``(observation [T*B, N, (W,) 35], action [T*B, N, D])``; the observation is the one the
        policy reads (the window for a windowed core).
    """
    td = env.rollout(steps, policy, break_when_any_done=False)
    key = policy.in_keys[0]
    obs = td.get(key)
    return obs.flatten(0, 1).contiguous(), td.get(("agents", "action")).flatten(0, 1)


def _write_onnx(module: nn.Module, example: torch.Tensor, path: Path, metadata: dict) -> None:
    try:
        import onnx
    except ImportError as err:
        raise ExportError(
            f"ONNX export needs onnx, onnxscript and onnxruntime ({err}): "
            "pip install 'torchrl-gdq[export]'"
        ) from err
    batch = torch.export.Dim("batch", min=1, max=1 << 16)
    torch.onnx.export(
        module,
        (example,),
        str(path),
        dynamo=True,
        input_names=["observation"],
        output_names=["action", "velocity"],
        dynamic_shapes=({0: batch},),
        external_data=False,
        verbose=False,
    )
    model = onnx.load(str(path))
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))


def _write_torchscript(
    module: nn.Module, example: torch.Tensor, path: Path, metadata: dict
) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", _JIT_DEPRECATED, FutureWarning)
        traced = torch.jit.trace(module, (example,), check_trace=False)
        torch.jit.save(traced, str(path), _extra_files=dict(metadata))


class ExportedPolicy:
    """An exported file, ready to decide: ``policy(observation) -> (action, velocity)``.

    Args:
        path: a ``.onnx`` file (run with onnxruntime) or a TorchScript ``.pt`` file. A
            TorchScript file is a program: load only files you made.
        backend: ``"onnx"`` or ``"torchscript"`` (default: from the suffix).
        threads: intra-op threads (1: one core per robot).

    Attributes:
        contract: the :class:`PolicyContract` stored in the file.
        config: the training config (a dict) stored in the file.
    """

    def __init__(self, path: str | Path, backend: str | None = None, threads: int = 1):
        path = Path(path)
        if backend is None:
            backend = "onnx" if path.suffix == ".onnx" else "torchscript"
        if backend not in FORMATS:
            raise ExportError(f"backend={backend!r} is not supported: expected one of {FORMATS}")
        self.path, self.backend = path, backend
        if backend == "onnx":
            try:
                import onnxruntime as ort
            except ImportError as err:
                raise ExportError(
                    f"running an ONNX policy needs onnxruntime ({err}): pip install 'torchrl-gdq[export]'"
                ) from err
            options = ort.SessionOptions()
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
            self._session = ort.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )
            meta = self._session.get_modelmeta().custom_metadata_map
        else:
            meta = {_CONTRACT_KEY: "", _CONFIG_KEY: ""}
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", _JIT_DEPRECATED, FutureWarning)
                self._module = torch.jit.load(str(path), map_location="cpu", _extra_files=meta)
            meta = {k: v.decode() if isinstance(v, bytes) else v for k, v in meta.items()}
        if not meta.get(_CONTRACT_KEY):
            raise ExportError(f"{path} holds no {_CONTRACT_KEY} metadata: not a torchrl-gdq export")
        self.contract = PolicyContract.from_json(meta[_CONTRACT_KEY])
        self.config = json.loads(meta[_CONFIG_KEY])

    def __call__(self, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(action int64 [B, (N,) D], velocity float32 [B, (N,) 2])`` of ``observation``
        ``[B, (N,) (W,) 35]`` float32."""
        obs = np.ascontiguousarray(observation, dtype=np.float32)
        if self.backend == "onnx":
            action, velocity = self._session.run(None, {"observation": obs})
            return action, velocity
        with torch.no_grad():
            action, velocity = self._module(torch.from_numpy(obs))
        return action.numpy(), velocity.numpy()
