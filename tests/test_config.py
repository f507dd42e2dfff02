"""Config validation: unknown keys, wrong types and impossible values name the key and value."""

import pytest
import torch

from torchrl_gdq import GlobalValueMixer, OthersMeanMixer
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
    # GDQ with the paper's estimator and one team value for the task's shared reward
    assert (cfg.algo.name, cfg.algo.gdq.output, cfg.algo.gdq.fit) == ("gdq_paper", "joint", "state")
    assert cfg.env.num_envs == 32
    nav = load_config()
    assert nav.env.n_robots == 4 and nav.model.num_cells == (128, 128)
    assert (nav.algo.gamma, nav.algo.loss_function, nav.algo.n_step) == (0.99, "smooth_l1", 10)
    assert (nav.algo.name, nav.algo.gdq.output) == ("gdq", "per_agent") and nav.env.num_envs == 16


def test_explicit_keys_beat_the_env_preset(tmp_path):
    cfg = load_config(overrides=["optim.lr=3e-4", "env=coop_nav", "env.n_robots=5"])
    assert cfg.optim.lr == 3e-4 and cfg.env.n_robots == 5 and cfg.model.activation == "tanh"
    path = tmp_path / "cfg.yaml"
    save_config(cfg, path)  # a saved coop_nav run loads back to the same config
    assert config_to_dict(load_config(path)) == config_to_dict(cfg)


def test_chosen_training_defaults_are_pinned():
    """The chosen defaults (docs page "Design choices and evidence"): a change must be a
    decision, made with new measurements, not an accident."""
    from torchrl_gdq.train import builders

    cfg = load_config()
    a, r, o, e = cfg.algo, cfg.replay, cfg.optim, cfg.exploration
    assert (a.name, a.gamma, a.n_step, a.loss_function) == ("gdq", 0.99, 10, "smooth_l1")
    assert (a.agent_target, a.target_update, a.tau) == (True, "soft", 0.005)
    g = a.gdq
    assert (g.global_value_weight, g.team_reward, g.output, g.fit) == (
        1.0,
        "mean",
        "per_agent",
        "action",
    )
    assert (r.prioritized, r.alpha, r.beta_start, r.beta_end) == (True, 0.6, 0.4, 1.0)
    assert (o.lr, o.grad_clip, o.lr_schedule, o.updates_per_batch) == (1e-3, 10.0, "constant", 4)
    assert (e.eps_start, e.eps_end, e.anneal_frames) == (1.0, 0.01, 60_000)
    assert load_config(overrides=["env=coop_nav"]).exploration.eps_end == 0.05
    assert cfg.env.lidar_encoding == "inverse"
    # progress paid along the shortest path round obstacles (the paper: the straight line)
    assert (cfg.env.progress, cfg.env.reward_sharing) == ("geodesic", 0.0)
    assert a.branch_loss == "mean"  # the branches' mean fitted to y_i (not every branch)
    small = load_config(overrides=["env.n_robots=2", "env.num_envs=2", "model.num_cells=[8]"])
    env = builders.make_env(small)
    loss, _ = builders.make_loss(small, builders.make_qnet(small, env), env)
    assert loss.global_value_weight == 1.0 and loss.team_reward == "mean"
    # V_G,i = V_i + w mean_{j != i} V_j + b (the paper: an MLP over all V_j, algo=gdq_paper)
    assert isinstance(loss.global_value_network.module, OthersMeanMixer)
    assert loss.delay_value and loss.branch_loss == "mean" and loss.estimator_fit == "action"
    assert loss.gamma.item() == pytest.approx(0.99)
    iql = load_config(overrides=["algo=iql", "env.n_robots=2"])
    assert builders.make_loss(iql, builders.make_qnet(iql, env), env)[0].branch_loss == "mean"
    # coop_nav keeps the paper's estimator: one joint V_G from an MLP over all V_j
    coop = load_config(overrides=["env=coop_nav", "env.n_robots=2", "model.num_cells=[8]"])
    loss = builders.make_loss(coop, builders.make_qnet(coop, env), env)[0]
    mixer = loss.global_value_network.module
    assert isinstance(mixer, GlobalValueMixer) and not mixer.per_agent
    widths = [m.out_features for m in mixer.net if isinstance(m, torch.nn.Linear)]
    assert widths == [64, 64, 1] and loss.estimator_fit == "state"
    assert loss.gamma.item() == pytest.approx(0.95)
    for algo, termination in (("qmix", "survival"), ("vdn", "agents")):
        mixed = load_config(overrides=[f"algo={algo}", "env.n_robots=2", "env.num_envs=2"])
        assert mixed.algo.mixer_termination == "auto"
        loss, _ = builders.make_loss(mixed, builders.make_qnet(mixed, env), env)
        assert loss.termination == termination


@pytest.mark.parametrize(
    "overrides, name, per_agent, fit",
    [
        ([], "OthersMeanMixer", True, "action"),
        (["algo=gdq_paper"], "GlobalValueMixer", True, "state"),
        (["algo=gdq_paper", "algo.gdq.output=joint"], "GlobalValueMixer", False, "state"),
        (["algo=gdq", "algo.gdq.fit=state"], "OthersMeanMixer", True, "state"),
        (["algo=gdq_paper", "algo.gdq.fit=action"], "GlobalValueMixer", True, "action"),
    ],
)
def test_gdq_presets_and_their_keys_reach_the_loss(overrides, name, per_agent, fit):
    from torchrl_gdq.train import builders

    small = ["env.n_robots=3", "env.num_envs=2", "model.num_cells=[8]", "algo.agent_target=false"]
    cfg = load_config(overrides=[*small, "algo.gdq.global_value_weight=0.25", *overrides])
    env = builders.make_env(cfg)
    loss, updater = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    mixer = loss.global_value_network.module
    assert type(mixer).__name__ == name and loss.estimator_fit == fit
    out = mixer(torch.zeros(5, 3, 1))
    assert out.shape == ((5, 3, 1) if per_agent else (5, 1))
    assert loss.global_value_weight == 0.25 and not loss.delay_value and updater is None
    if name == "GlobalValueMixer":
        assert [m.out_features for m in mixer.net if isinstance(m, torch.nn.Linear)][:2] == [64, 64]


def test_gdq_preset_limits_are_named():
    with pytest.raises(ConfigError, match="algo.gdq.output='joint' is not allowed with algo=gdq"):
        load_config(overrides=["algo.gdq.output=joint"])
    with pytest.raises(ConfigError, match=r"algo=gdq needs env.n_robots >= 2 \(got 1\)"):
        load_config(overrides=["env.n_robots=1"])
    assert load_config(overrides=["algo=gdq_paper", "env.n_robots=1"]).env.n_robots == 1
    # the baselines build no estimator: GDQ's limits do not stop them
    assert load_config(overrides=["algo=iql", "env.n_robots=1"]).env.n_robots == 1
    # on coop_nav, algo=gdq brings its own per-robot output over the task's joint one
    assert load_config(overrides=["env=coop_nav", "algo=gdq"]).algo.gdq.output == "per_agent"


@pytest.mark.parametrize(
    "key, value, fragment",
    [
        ("algo.estimator_residual", "true", "algo=gdq"),
        ("algo.estimator_equivariant", "false", "algo=gdq_paper"),
        ("algo.estimator_others_only", "true", "algo=gdq"),
        ("algo.estimator_num_cells", "[64, 64]", "algo=gdq_paper"),
        ("algo.estimator_fit", "state", "algo.gdq.fit"),
        ("algo.estimator_output", "joint", "algo.gdq.output"),
        ("algo.global_value_weight", "0.5", "algo.gdq.global_value_weight"),
        ("algo.team_reward", "sum", "algo.gdq.team_reward"),
        ("algo.estimator_target", "false", "algo.agent_target"),
        ("algo.next_value_from", "online", "algo.agent_target"),
        ("algo.estimator_baseline", "true", "drop the key"),
        ("algo.global_termination", "all", "surviving share"),
    ],
)
def test_old_keys_are_refused_with_the_new_spelling(key, value, fragment, tmp_path):
    with pytest.raises(ConfigError, match=f"config key '{key}' is gone") as err:
        load_config(overrides=[f"{key}={value}"])
    assert fragment in str(err.value)
    path = tmp_path / "old.yaml"  # an old run's config file: the same message
    path.write_text(f"algo:\n  {key.split('.')[1]}: {value}\n")
    with pytest.raises(ConfigError, match=f"config key '{key}' is gone"):
        load_config(path)
