"""Config loading: defaults are the paper's, extends/overrides merge, bad input names the key."""

import dataclasses

import pytest

from qsne_jax.config import (Config, ConfigError, from_stored, load_config, parse_seeds, replace, to_dict,
                             with_overrides)


def test_defaults_are_paper_values():
    cfg = load_config()
    assert cfg.ppo.lr == 3e-4 and cfg.ppo.gamma == 0.99 and cfg.ppo.gae_lambda == 0.95
    assert cfg.ppo.clip_eps == 0.2 and cfg.ppo.ent_coef == 0.01 and cfg.ppo.total_steps == 100_000
    assert cfg.degrade.p_drop == 0.5 and cfg.degrade.p_noise == 0.5 and cfg.degrade.noise_std_m == 2.0
    assert cfg.env.horizon == 1500 and cfg.lidar.num_rays == 720 and cfg.lidar.range_max_m == 30.0
    hash(cfg)  # static argument of jit


def test_extends_and_overrides(tmp_path):
    (tmp_path / "base.toml").write_text('[ppo]\nlr = 1e-3\nnum_envs = 8\n[world]\nname = "lab"\n')
    (tmp_path / "v.toml").write_text('extends = "base.toml"\n[ppo]\nnum_envs = 4\n')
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
    (tmp_path / "qsne.toml").write_text('extends = "' + str(CONFIG_DIR / "base.toml") + '"\n[agent]\nencoder = "mlp"\n')
    assert load_config("qsne.toml").agent.encoder == "mlp"  # a file in the folder wins
    with pytest.raises(ConfigError, match="config file not found.*shipped configs: base, cpu_default, llm, lstm_td3, paper"):
        load_config("nope.toml")


def test_paper_config_differs_from_the_defaults_only_in_budget_and_epochs():
    """configs/paper.toml undoes every "not in the paper" deviation of base.toml and its variant
    files (the defaults are off / 0); what is left is the batch of layouts, the step budget and
    the paper's 10 epochs (the default is 4)."""
    a, b = to_dict(load_config("paper.toml")), to_dict(Config())
    diff = {(s, k) for s in a if isinstance(a[s], dict) for k in a[s] if a[s][k] != b[s][k]}
    assert diff == {("world", "num_layouts"), ("ppo", "total_steps"), ("ppo", "epochs")}
