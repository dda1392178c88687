"""Config loading: one source of defaults (what `qsne train` runs), the paper's values in paper.toml,
extends/overrides merge, bad input names the key."""

import dataclasses

import pytest

from qsne_jax.config import (Config, ConfigError, from_stored, load_config, parse_seeds, replace, to_dict,
                             with_overrides)


def test_defaults_are_what_qsne_train_runs_and_keep_the_papers_unchanged_values():
    from qsne_jax import cli

    args = cli._parser().parse_args(["train"])
    assert cli._load_cfg(args) == load_config() == Config()
    cfg = load_config()
    # Table 3 / section 3.1 values nothing deviates from
    assert cfg.ppo.lr == 3e-4 and cfg.ppo.gamma == 0.99 and cfg.ppo.gae_lambda == 0.95
    assert cfg.ppo.clip_eps == 0.2 and cfg.ppo.vf_coef == 0.5 and cfg.ppo.recon_coef == 0.1
    assert cfg.degrade.p_drop == 0.5 and cfg.degrade.p_noise == 0.5 and cfg.degrade.noise_std_m == 2.0
    assert cfg.env.horizon == 1500 and cfg.lidar.num_rays == 720 and cfg.lidar.range_max_m == 30.0
    assert cfg.agent.encoder == "pqc" and cfg.semantic.mode == "async" and not cfg.agent.shield
    assert cfg.ppo.total_steps == 102_400  # the CPU-sized default run
    hash(cfg)  # static argument of jit


def test_extends_and_overrides(tmp_path):
    (tmp_path / "base.toml").write_text('[ppo]\nlr = 1e-3\nnum_envs = 8\n[world]\nname = "lab"\n')
    (tmp_path / "v.toml").write_text('extends = "base.toml"\n[ppo]\nnum_envs = 4\nnum_minibatches = 2\n')
    cfg = load_config(tmp_path / "v.toml", ["ppo.lr=2e-4", "world.name=parking", "agent.init_std=[0.2, 0.1]"])
    assert cfg.ppo.num_envs == 4 and cfg.ppo.lr == 2e-4 and cfg.world.name == "parking"
    assert cfg.agent.init_std == (0.2, 0.1)
    assert isinstance(cfg.ppo.lr, float)
    assert load_config(None, ["ppo.lr=1"]).ppo.lr == 1.0  # an int where a float is expected is fine


@pytest.mark.parametrize(
    "override,match",
    [
        ("ppo.lrate=1e-4", r"unknown config key 'ppo.lrate'; valid keys here: .*\blr\b"),
        ("pop.lr=1e-4", r"unknown config key 'pop'; valid keys here: .*\bppo\b"),
        ("ppo.num_envs=1.5", r"ppo.num_envs = 1.5: expected an integer"),
        ("ppo.lr=fast", r"ppo.lr = 'fast': expected a number"),
        ("agent.encoder=cnn", r"agent.encoder = 'cnn' is not valid: expected one of 'pqc', 'mlp', 'fourier', 'none'"),
        ("ppo.lr_decay=1", r"expected true or false"),
        ("ppo", r"must look like section.key=value"),
        ("ppo.lr.x=1", r"ppo.lr = \{'x': 1\}: expected a number"),
        # ranges
        ("ppo.total_steps=-5", r"ppo.total_steps = -5 is out of range: expected a value >= 1"),
        ("degrade.p_drop=1.5", r"degrade.p_drop = 1.5 is out of range: expected a value in \[0.0, 1.0\]"),
        ("ppo.recon_rays=0", r"ppo.recon_rays = 0 is out of range: expected a value in \[1, 720\]"),
        ("ppo.lr=0", r"ppo.lr = 0.0 is out of range: expected a value > 0.0"),
        ("agent.init_std=[0.3, 0]", r"agent.init_std\[1\] = 0.0 is out of range"),
        ("curriculum.advance_success=2", r"curriculum.advance_success = 2.0 is out of range"),
        ("agent.action_dist=beta", r"agent.action_dist = 'beta' is not valid: expected one of 'gaussian', 'tanh'"),
        ("world.start_goal_min_m=20", r"world.start_goal_min_m \(20.0\) must not exceed world.start_goal_max_m"),
    ],
)
def test_bad_overrides_name_the_key(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(None, [override])


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[ppo\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(tmp_path / "bad.toml")
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_config(tmp_path / "a.toml")


def test_round_trip_and_replace():
    cfg = replace(Config(), ppo={"lr": 1e-4})
    assert cfg.ppo.lr == 1e-4 and cfg.world == Config().world
    data = to_dict(cfg)
    assert load_config(None, [f"ppo.lr={data['ppo']['lr']}"]).ppo == cfg.ppo
    assert dataclasses.is_dataclass(cfg)


def test_a_stored_config_with_retired_keys_loads_and_a_new_one_is_refused():
    """A run folder written before sim.solver_* retired still loads; a config naming them now
    is refused like any unknown key."""
    stored = to_dict(Config())
    stored["sim"].update(solver_iterations=1, solver_ls_iterations=4, solver_tolerance=1e-4)
    assert from_stored(stored) == Config()
    with pytest.raises(ConfigError, match="unknown config key 'sim.solver_iterations'"):
        load_config(None, ["sim.solver_iterations=1"])
    stored["sim"]["slip_stdd"] = 0.1  # only the retired keys are dropped
    with pytest.raises(ConfigError, match="unknown config key 'sim.slip_stdd'"):
        from_stored(stored)


def test_with_overrides_applies_and_validates():
    base = load_config("ppo_lstm.toml")
    cfg = with_overrides(base, ["agent.shield=true", "world.name=lab"])
    assert cfg.agent.shield and cfg.world.name == "lab" and cfg.ppo == base.ppo
    with pytest.raises(ConfigError, match="scan_fusion"):
        with_overrides(base, ["agent.shield=true", "agent.scan_fusion_scans=0"])
    with pytest.raises(ConfigError):
        with_overrides(base, ["agent.no_such_key=1"])


def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,3,7") == [0, 3, 7]
    for bad in ("1,1", "x-2", ""):
        with pytest.raises(ConfigError, match="bad seeds"):
            parse_seeds(bad)


def test_ray_count_is_fixed_at_720():
    with pytest.raises(ConfigError, match="lidar.num_rays = 360 is out of range"):
        load_config(None, ["lidar.num_rays=360"])


def test_shipped_configs_by_name_from_any_folder(tmp_path, monkeypatch):
    from qsne_jax.config import CONFIG_DIR, config_path

    monkeypatch.chdir(tmp_path)
    assert config_path("qsne.toml") == CONFIG_DIR / "qsne.toml" == config_path("qsne")
    assert load_config("ppo_lstm").agent.encoder == "none"
    (tmp_path / "qsne.toml").write_text('[agent]\nencoder = "mlp"\n')
    assert load_config("qsne.toml").agent.encoder == "mlp"  # a file in the folder wins
    with pytest.raises(ConfigError, match="config file not found.*shipped configs: llm, lstm_td3, paper"):
        load_config("nope.toml")


def test_paper_config_holds_the_papers_values_and_only_the_deviations():
    """configs/paper.toml sets back exactly the settings the defaults change, to the paper's
    values (Table 3, sections 2.1 and 3.1, written out here from the paper)."""
    import tomllib

    from qsne_jax.config import CONFIG_DIR

    paper = load_config("paper.toml")
    assert (paper.env.reward_no_progress, paper.env.reward_progress_per_m) == (-0.5, 0.0)
    assert paper.env.progress_distance == "euclidean" and paper.env.goal_input == "goal"
    assert paper.agent.init_std == (0.1, 0.05) and paper.ppo.ent_coef == 0.01
    assert (paper.ppo.num_envs, paper.ppo.rollout_steps, paper.ppo.epochs, paper.ppo.num_minibatches) == (16, 128, 10, 4)
    assert paper.ppo.recon_rays == 720 and paper.agent.action_dist == "gaussian"
    assert paper.agent.scan_fusion_scans == 0 and paper.agent.scan_features == "off"
    assert not (paper.agent.shield or paper.agent.clearance_input or paper.agent.odometry_input or paper.curriculum.enabled)
    assert paper.ppo.shield_teacher_coef == 0.0
    # every key the file gives differs from what it extends, and what it does not give is the same
    raw = tomllib.loads((CONFIG_DIR / "paper.toml").read_text())
    given = {(s, k) for s, t in raw.items() if isinstance(t, dict) for k in t}
    a, b = to_dict(paper), to_dict(load_config("qsne.toml"))
    diff = {(s, k) for s in a if isinstance(a[s], dict) for k in a[s] if a[s][k] != b[s][k]}
    assert diff == given


@pytest.mark.parametrize("name", ["qsne", "ppo_lstm", "pqc", "llm", "paper", "lstm_td3", "risk_td3"])
def test_no_shipped_config_restates_a_value_it_would_inherit(name):
    """One source of defaults: a shipped file gives a key only to change it."""
    import tomllib

    from qsne_jax.config import CONFIG_DIR

    raw = tomllib.loads((CONFIG_DIR / f"{name}.toml").read_text())
    parent = load_config(raw["extends"]) if "extends" in raw else Config()
    a, b = to_dict(load_config(name)), to_dict(parent)
    given = {(s, k) for s, t in raw.items() if isinstance(t, dict) for k in t}
    assert {(s, k) for s, k in given if a[s][k] == b[s][k]} == set()


def test_stored_config_without_a_later_key_loads_with_the_value_it_ran_with():
    from qsne_jax.config import ADDED

    old = to_dict(Config())
    for section, keys in ADDED.items():
        for k in keys:
            del old[section][k]
    cfg = from_stored(old)
    assert cfg.agent.clearance_input is False and cfg.ppo.shield_teacher_coef == 0.0
    assert Config().agent.clearance_input is True  # today's default differs


