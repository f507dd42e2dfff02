"""Config validation: unknown keys, wrong types and impossible values name the key and value."""

import pytest
import torch

from torchrl_gdq.train.config import (
    ConfigError,
    TrainConfig,
    config_from_dict,
    config_to_dict,
    load_config,
    save_config,
)


def test_defaults_are_valid():
    cfg = TrainConfig()
    assert cfg.algo.name == "gdq" and cfg.env.n_robots == 4


def test_overrides_and_section_shorthand():
    cfg = load_config(
        overrides=[
            "algo=qmix",
            "env.n_robots=8",
            "model.num_cells=[64, 64]",
            "optim.lr=3e-4",
            "algo.agent_target=false",
        ]
    )
    assert cfg.algo.name == "qmix"
    assert cfg.env.n_robots == 8
    assert cfg.model.num_cells == (64, 64)
    assert cfg.optim.lr == pytest.approx(3e-4)
    assert cfg.algo.agent_target is False


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("algo.nope=1", "unknown config key 'algo.nope'"),
        ("nope=1", "unknown config key 'nope'"),
        ("algo=sarsa", "algo.name='sarsa' is not allowed"),
        ("env.n_robots=2.5", "env.n_robots=2.5 has the wrong type"),
        ("env.n_robots=true", "env.n_robots=True has the wrong type"),
        ("algo.n_step=0", "algo.n_step=0 is not allowed"),
        ("exploration.eps_start=1.5", "exploration.eps_start=1.5 is not allowed"),
        ("exploration.eps_end=-0.1", "exploration.eps_end=-0.1 is not allowed"),
        ("replay.batch_size=300000", "replay.batch_size=300000 is larger than replay.capacity"),
        ("algo.gamma=1.2", "algo.gamma=1.2 is not allowed"),
        ("model.core=lstm", "needs env.history >= 1"),
        ("model.core=stack", "model.core='stack' needs env.history >= 2 (got 0)"),
        ("frames_per_batch=100", "not a multiple of env.num_envs=16"),
        ("algo.agent_target=maybe", "algo.agent_target='maybe' has the wrong type"),
        ("logging.backends=[csv, mlflow]", "logging.backends"),
        ("seed", "not of the form key=value"),
    ],
)
def test_bad_values_are_refused_with_the_key(override, fragment):
    with pytest.raises(ConfigError, match=None) as err:
        load_config(overrides=[override])
    assert fragment in str(err.value)


def test_yaml_round_trip(tmp_path):
    cfg = load_config(overrides=["algo=vdn", "model.num_cells=[32]", "seed=7"])
    path = tmp_path / "cfg.yaml"
    save_config(cfg, path)
    again = load_config(path)
    assert config_to_dict(again) == config_to_dict(cfg)
    # a file, then overrides on top
    assert load_config(path, ["seed=9"]).seed == 9


def test_yaml_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("algo:\n  gamma: high\n")
    with pytest.raises(ConfigError, match="algo.gamma='high' has the wrong type"):
        load_config(bad)
    with pytest.raises(ConfigError, match="expected a mapping"):
        config_from_dict({"algo": {"name": "gdq"}, "replay": 3})


@pytest.mark.parametrize(
    "how",
    [
        {"overrides": ["env=coop_nav"]},
        {"overrides": ["env.name=coop_nav"]},
        {"file": "env: coop_nav\n"},
    ],
)
def test_coop_nav_brings_the_papers_defaults(tmp_path, how):
    """Section III-C: 3 agents, 2x64 tanh networks, Adam's default lr; navigation keeps its own."""
    path = None
    if "file" in how:
        path = tmp_path / "c.yaml"
        path.write_text(how["file"])
    cfg = load_config(path, how.get("overrides", []))
    assert cfg.env.n_robots == 3
    assert cfg.model.num_cells == (64, 64) and cfg.model.activation == "tanh"
    assert cfg.model.stream_cells == 0 and cfg.optim.lr == 1e-3
    # the protocol's settings where the task differs from navigation (the lr now coincides)
    assert (cfg.algo.gamma, cfg.algo.loss_function, cfg.algo.n_step) == (0.95, "l2", 3)
    assert cfg.algo.estimator_output == "joint" and cfg.env.num_envs == 32
    nav = load_config()
    assert nav.env.n_robots == 4 and nav.model.num_cells == (128, 128)
    assert (nav.algo.gamma, nav.algo.loss_function, nav.algo.n_step) == (0.99, "smooth_l1", 10)
    assert nav.algo.estimator_output == "per_agent" and nav.env.num_envs == 16


def test_explicit_keys_beat_the_env_preset(tmp_path):
    cfg = load_config(overrides=["optim.lr=3e-4", "env=coop_nav", "env.n_robots=5"])
    assert cfg.optim.lr == 3e-4 and cfg.env.n_robots == 5 and cfg.model.activation == "tanh"
    path = tmp_path / "cfg.yaml"
    save_config(cfg, path)  # a saved coop_nav run loads back to the same config
    assert config_to_dict(load_config(path)) == config_to_dict(cfg)


def test_chosen_training_defaults_are_pinned():
    """The defaults chosen by the stability study (docs/gdq-stability.md): a change must be a
    decision, made with new measurements, not an accident."""
    from torchrl_gdq.train import builders

    cfg = load_config()
    a, r, o, e = cfg.algo, cfg.replay, cfg.optim, cfg.exploration
    assert (a.name, a.gamma, a.n_step, a.loss_function) == ("gdq", 0.99, 10, "smooth_l1")
    assert (a.agent_target, a.target_update, a.tau) == (True, "soft", 0.005)
    assert (a.global_value_weight, a.team_reward, a.global_termination) == (1.0, "mean", "survival")
    assert (a.estimator_output, a.next_value_from) == ("per_agent", "auto")
    assert (r.prioritized, r.alpha, r.beta_start, r.beta_end) == (True, 0.6, 0.4, 1.0)
    assert (o.lr, o.grad_clip, o.lr_schedule, o.updates_per_batch) == (1e-3, 10.0, "constant", 4)
    assert (e.eps_start, e.eps_end, e.anneal_frames) == (1.0, 0.01, 60_000)
    assert load_config(overrides=["env=coop_nav"]).exploration.eps_end == 0.05
    assert cfg.env.lidar_encoding == "inverse"
    # progress paid along the shortest path round obstacles (the paper: the straight line)
    assert (cfg.env.progress, cfg.env.reward_sharing) == ("geodesic", 0.0)
    # V_G,i = V_i + a linear map of the others' mean V_j (the paper: an MLP over all V_j)
    assert (a.estimator_residual, a.estimator_equivariant, a.estimator_target) == (True, True, True)
    assert a.estimator_others_only and a.estimator_num_cells == ()
    assert a.branch_loss == "mean"  # the branches' mean fitted to y_i (not every branch)
    assert a.estimator_fit == "action"  # V_G + Ã(s, a) to the robots' kind of target
    assert not a.estimator_baseline  # the robot target bootstraps on V_G' alone (the paper)
    small = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[8]"])
    env = builders.make_env(small)
    loss, _ = builders.make_loss(small, builders.make_qnet(small, env), env)
    assert loss.global_value_weight == 1.0 and loss.team_reward == "mean"
    mixer = loss.global_value_network.module
    assert mixer.per_agent and mixer.others_only  # one V_G,i per robot, from the others' mean
    assert len(mixer.net) == 1 and mixer.net[0].in_features == 1  # one linear layer
    assert loss.global_termination == "survival" and loss.next_value_from == "target"
    assert loss.agent_target and loss.branch_loss == "mean" and loss.estimator_fit == "action"
    assert not loss.estimator_baseline
    iql = load_config(overrides=["algo=iql", "env.n_robots=2"])
    assert builders.make_loss(iql, builders.make_qnet(iql, env), env)[0].branch_loss == "mean"
    # coop_nav keeps the paper's estimator: one joint V_G from an MLP over all V_j
    coop = load_config(overrides=["env=coop_nav"]).algo
    assert (coop.estimator_residual, coop.estimator_equivariant, coop.estimator_others_only) == (
        False,
        False,
        False,
    )
    assert (coop.estimator_num_cells, coop.estimator_output) == ((64, 64), "joint")
    assert coop.estimator_fit == "state"  # the paper's fit (the action fit is navigation's)
    for algo, termination in (("qmix", "survival"), ("vdn", "agents")):
        mixed = load_config(overrides=[f"algo={algo}", "env.n_robots=2", "env.num_envs=2"])
        assert mixed.algo.mixer_termination == "auto"
        loss, _ = builders.make_loss(mixed, builders.make_qnet(mixed, env), env)
        assert loss.termination == termination


def test_estimator_switch_combinations_are_checked():
    with pytest.raises(ConfigError, match="needs algo.estimator_residual=true and") as err:
        load_config(overrides=["algo.estimator_equivariant=false"])  # others_only by default
    assert "(got True and False)" in str(err.value)
    with pytest.raises(ConfigError, match=r"needs env.n_robots >= 2 \(got 1\)") as err:
        load_config(overrides=["env.n_robots=1"])  # the defaults read the others' mean
    assert "algo.estimator_equivariant=false algo.estimator_others_only=false" in str(err.value)
    one = ["env.n_robots=1", "algo.estimator_equivariant=false", "algo.estimator_others_only=false"]
    assert load_config(overrides=one).env.n_robots == 1  # the fix the message names works
    # the baselines build no estimator: its switches do not stop them
    iql = load_config(overrides=["algo=iql", "algo.estimator_equivariant=true", "env.n_robots=1"])
    assert iql.algo.name == "iql" and iql.env.n_robots == 1


def test_estimator_switches_reach_the_loss():
    from torchrl_gdq.train import builders

    cfg = load_config(
        overrides=[
            "env.n_robots=3",
            "env.num_envs=2",
            "model.num_cells=[8]",
            "algo.estimator_equivariant=true",
            "algo.estimator_residual=true",
            "algo.estimator_others_only=true",
            "algo.estimator_target=false",
        ]
    )
    env = builders.make_env(cfg)
    loss, updater = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    mixer = loss.global_value_network.module
    assert mixer.equivariant and mixer.residual and mixer.per_agent and mixer.others_only
    assert not loss.estimator_target and updater._target_names == ["target_agent_network_params"]


def test_estimator_widths_reach_the_mixer():
    from torchrl_gdq.train import builders

    def widths(cells: str) -> list[int]:
        cfg = load_config(
            overrides=["env.n_robots=2", "env.num_envs=2", f"algo.estimator_num_cells={cells}"]
        )
        env = builders.make_env(cfg)
        loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
        net = loss.global_value_network.module.net
        return [layer.out_features for layer in net if isinstance(layer, torch.nn.Linear)]

    # the defaults' estimator is shared by the robots: one output, V_G,i for each robot in turn
    assert widths("[64, 64]") == [64, 64, 1] and load_config().algo.estimator_num_cells == ()
    assert widths("[8]") == [8, 1]
    assert widths("[]") == [1]  # one linear layer
    with pytest.raises(ConfigError, match=r"algo.estimator_num_cells=\(8, 0\) is not allowed"):
        load_config(overrides=["algo.estimator_num_cells=[8, 0]"])
