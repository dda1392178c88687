"""The network: parameter counts, Gaussian head, and replay == rollout (the PPO contract)."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from qsne_jax import obs_layout
from qsne_jax.agent import policy, semantic, shield
from qsne_jax.config import Config, load_config, replace
from qsne_jax.sim.degrade import NULL_RANGE_M
from conftest import paper_config

E_IN = 12  # small synthetic embedding width keeps the test fast


def variant_on_defaults(name: str) -> Config:
    """The paper's network (configs/paper.toml) with the variant's defining keys (encoder,
    semantic mode) read from its config file: the counts below are for the paper's network
    without the deviations' extra inputs."""
    v = load_config(name)
    return replace(load_config("paper"), agent={"encoder": v.agent.encoder}, semantic={"mode": v.semantic.mode})


def lstm_block(n_in, h=128):
    return 4 * h * (n_in + h + 1)


HEADS = (128 * 64 + 64 + 64 * 64 + 64 + 64 * 2 + 2) + 2 + (128 * 64 + 64 + 64 * 64 + 64 + 64 + 1)
DECODER = 128 * 256 + 256 + 256 * 720 + 720
NONE_ENC = 726 * 64 + 64  # encoders.normalised_observation: 720 ranges + 6 odometry


@pytest.mark.parametrize(
    "variant,want",
    [
        ("ppo_lstm", NONE_ENC + lstm_block(64) + HEADS + DECODER),
        ("pqc", 48 + lstm_block(6) + HEADS + DECODER),
        ("llm", NONE_ENC + lstm_block(64 + 256) + (384 * 256 + 256) + HEADS + DECODER),
        ("qsne", 48 + lstm_block(6 + 256) + (384 * 256 + 256) + HEADS + DECODER),
    ],
)
def test_param_counts_per_variant(variant, want):
    cfg = variant_on_defaults(variant)
    assert policy.param_count(cfg, 384)["total"] == want


def test_odometry_input_widens_the_lstm_input_by_six():
    cfg = variant_on_defaults("pqc")
    wide = replace(cfg, agent={"odometry_input": True})
    assert policy.lstm_input_dim(wide) == policy.lstm_input_dim(cfg) + 6
    assert policy.param_count(wide, 384)["total"] == policy.param_count(cfg, 384)["total"] + 4 * 128 * 6


@pytest.mark.parametrize("variant,want", [("ppo_lstm", ("none", "off")), ("pqc", ("pqc", "off")),
                                          ("llm", ("none", "async")), ("qsne", ("pqc", "async"))])
def test_variant_configs_are_the_papers(variant, want):
    c = load_config(variant)
    assert (c.agent.encoder, c.semantic.mode) == want


def test_gaussian_log_prob_and_entropy():
    mean = jnp.array([0.3, -0.1])
    log_std = jnp.log(jnp.array([0.1, 0.05]))
    a = jnp.array([0.45, 0.02])
    want = stats.norm.logpdf(0.45, 0.3, 0.1) + stats.norm.logpdf(0.02, -0.1, 0.05)
    np.testing.assert_allclose(float(policy.log_prob(mean, log_std, a)), want, rtol=1e-5)
    want_h = stats.norm.entropy(0, 0.1) + stats.norm.entropy(0, 0.05)
    np.testing.assert_allclose(float(policy.entropy(log_std)), want_h, rtol=1e-5)


def test_tanh_log_prob_is_the_density_of_the_command():
    """The squashed policy's log-prob is a density over the command box: it integrates to 1
    over [0, v_max] x [-w_max, w_max] and equals N(u) / |d command / du| with the Jacobian
    taken by finite differences of ``command``."""
    cfg = replace(paper_config(), agent={"action_dist": "tanh"})
    mean = jnp.array([-0.4, 0.3])
    log_std = jnp.log(jnp.array([0.5, 0.8]))
    # density on a midpoint grid of the box, through the inverse squash
    n = 400
    v = (np.arange(n) + 0.5) / n * cfg.sim.max_v_mps
    w = ((np.arange(n) + 0.5) / n * 2 - 1) * cfg.sim.max_w_radps
    vv, ww = np.meshgrid(v, w, indexing="ij")
    u = np.stack([np.arctanh(vv / cfg.sim.max_v_mps * 2 - 1), np.arctanh(ww / cfg.sim.max_w_radps)], -1)
    lp = np.asarray(policy.action_log_prob(mean, log_std, jnp.asarray(u, jnp.float32), cfg))
    cell = (cfg.sim.max_v_mps / n) * (2 * cfg.sim.max_w_radps / n)
    np.testing.assert_allclose(np.exp(lp).sum() * cell, 1.0, atol=5e-3)
    # change of variables by hand at a few raw samples, large |u| included: the squash written
    # out in float64, its Jacobian by central differences
    lo = np.array([0.0, -cfg.sim.max_w_radps])
    hi = np.array([cfg.sim.max_v_mps, cfg.sim.max_w_radps])
    squash = lambda x: lo + (hi - lo) * (np.tanh(x) + 1) / 2
    for raw in ([0.2, -0.7], [2.5, 3.0], [-4.0, 0.0]):
        raw = np.array(raw, np.float64)
        np.testing.assert_allclose(np.asarray(policy.command(jnp.asarray(raw, jnp.float32), cfg)), squash(raw), atol=1e-6)
        eps = 1e-6
        jac = [(squash(raw + eps * e) - squash(raw - eps * e))[i] / (2 * eps) for i, e in enumerate(np.eye(2))]
        want = (stats.norm.logpdf(raw, np.asarray(mean), np.exp(np.asarray(log_std))).sum()
                - np.log(np.abs(jac)).sum())
        got = float(policy.action_log_prob(mean, log_std, jnp.asarray(raw, jnp.float32), cfg))
        np.testing.assert_allclose(got, want, rtol=2e-3, atol=2e-3)
    # commands stay inside the box, the initial mean maps to the configured command
    c = np.asarray(policy.command(jnp.array([[-30.0, 30.0], [30.0, -30.0]]), cfg))
    assert c.min(0)[0] >= 0.0 and c.max(0)[0] <= cfg.sim.max_v_mps and np.abs(c[:, 1]).max() <= cfg.sim.max_w_radps
    cfg2 = replace(cfg, agent={"init_action_mean": (0.5, 0.25)})
    np.testing.assert_allclose(np.asarray(policy.command(policy.initial_mean_raw(cfg2), cfg2)), [0.5, 0.25], atol=1e-5)


def random_obs(rng, t, b):
    scan = rng.uniform(0.3, 30.0, (t, b, 720)).astype(np.float32)
    scan[rng.uniform(size=scan.shape) < 0.5] = NULL_RANGE_M
    dx, dy = rng.normal(0, 5, (2, t, b))
    d = np.stack([dx, dy, np.arctan2(dy, dx), rng.uniform(0, 2, (t, b)), rng.uniform(-1, 1, (t, b))], -1)
    return jnp.asarray(np.concatenate([scan, d.astype(np.float32)], -1))


@functools.lru_cache(maxsize=None)
def jit_rollout(cfg):
    """The trainer's rollout pattern: lax.scan over steps of act_batch, one step at a time."""

    @jax.jit
    def go(params, tables, obs, resets, carry0, key):
        def body(carry, xs):
            o, r, k = xs
            return policy.act_batch(params, tables, carry, o, r, k, cfg)

        keys = jax.random.split(key, obs.shape[0])
        return jax.lax.scan(body, carry0, (obs, resets, keys))

    return go


@functools.lru_cache(maxsize=None)
def jit_replay(cfg):
    """The learner's replay: network_unroll from the saved carry, log-prob of the stored action."""

    @jax.jit
    def go(params, tables, obs, sem_out, resets, carry0, actions):
        net, carry_t = policy.network_unroll(params, tables, obs, sem_out, resets, carry0, cfg)
        return net, carry_t, policy.action_log_prob(net.mean, net.log_std, actions, cfg)

    return go


SMALL = {"lstm_size": 16, "head_hidden": 8, "decoder_hidden": 16, "none_features": 8}
# One small config shared by several tests (one compile of each function).
SYNC_AGENT = {"encoder": "mlp", "init_action_mean": (0.5, 0.0), **SMALL}
SYNC_CFG = replace(paper_config(), agent=SYNC_AGENT, semantic={"mode": "sync"})
init_j = jax.jit(policy.init, static_argnums=(1, 2))


@pytest.mark.parametrize(
    "agent,sem_mode",
    [
        # full QSNE structure (small widths: init's QRs and normals dominate the test otherwise)
        ({"encoder": "pqc", "policy_scan": "corrected", **SMALL}, "async"),
        (SYNC_AGENT, "sync"),  # blocking LLM: held steps
        # the batched replay path (raw scan): precomputed inputs, tanh actions, conv scan features
        ({"encoder": "pqc", "action_dist": "tanh", "scan_features": "conv", "scan_features_dim": 8,
          "odometry_input": True, **SMALL}, "async"),
    ],
)
def test_replay_reproduces_rollout(agent, sem_mode):
    cfg = replace(paper_config(), agent=agent, semantic={"mode": sem_mode})
    t_len, b = 12, 3
    rng = np.random.default_rng(0)
    tables = semantic.synthetic_tables(7, k=8, embed_in_dim=E_IN)
    params = init_j(jax.random.key(0), cfg, E_IN)
    obs = random_obs(rng, t_len, b)
    resets = np.zeros((t_len, b), bool)
    resets[0] = True
    resets[5, 1] = True  # env 1 starts a new episode mid-rollout
    resets = jnp.asarray(resets)
    carry0 = policy.init_carry(cfg, (b,))
    carry_t, out = jit_rollout(cfg)(params, tables, obs, resets, carry0, jax.random.key(1))

    # the learner's replay from the saved carry and the stored obs / sem outputs / resets
    net, net_t, lp = jit_replay(cfg)(params, tables, obs, out.sem, resets, carry0.net, out.action)
    np.testing.assert_allclose(np.asarray(lp), np.asarray(out.log_prob), atol=1e-5)  # ratio == 1
    np.testing.assert_allclose(np.asarray(net.value), np.asarray(out.value), atol=1e-5)
    np.testing.assert_allclose(np.asarray(net.decoded_m), np.asarray(out.decoded_m), atol=1e-4)
    for a, c in zip(jax.tree_util.tree_leaves(net_t), jax.tree_util.tree_leaves(carry_t.net)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), atol=1e-5)
    dec = np.asarray(out.decoded_m)
    assert dec.min() >= 0.0 and dec.max() <= 30.0

    # the pre-step reset zeroes whatever carry comes in: a garbage carry0 gives the same outputs
    junk = jax.tree_util.tree_map(lambda x: np.asarray(x) + 3.0, carry0.net)
    net_j, _, _ = jit_replay(cfg)(params, tables, obs, out.sem, resets, junk, out.action)
    np.testing.assert_allclose(np.asarray(net_j.mean), np.asarray(net.mean), atol=1e-6)

    held = np.asarray(out.sem.held)
    if sem_mode == "sync":
        assert held.any() and not held.all()
        # where held, the env gets the previous executed action and the LSTM does not advance
        ex = np.asarray(out.action_exec)
        for t in range(1, t_len):
            for e in range(b):
                if held[t, e] and not resets[t, e]:
                    np.testing.assert_array_equal(ex[t, e], ex[t - 1, e])
                if held[t, e] and resets[t, e]:
                    np.testing.assert_array_equal(ex[t, e], 0.0)
        # a held step leaves the carry as it was: replaying with held dropped changes h
    else:
        assert not held.any()
        # two programs (the jitted rollout and eager ops) may round differently in the last bit
        np.testing.assert_allclose(np.asarray(out.action_exec), np.asarray(policy.command(out.action, cfg)), rtol=1e-6, atol=1e-6)
        if cfg.agent.action_dist == "tanh":
            assert not np.array_equal(np.asarray(out.action_exec), np.asarray(out.action))
        if cfg.agent.policy_scan == "corrected":
            # corrected-scan input: the carry holds the last decoded scan
            np.testing.assert_allclose(np.asarray(carry_t.net.prev_scan_m), dec[-1], atol=1e-5)
        else:
            # raw input: the decoder output never enters the carry (the rollout need not run it)
            assert not np.asarray(carry_t.net.prev_scan_m).any()
        assert np.all(np.asarray(carry_t.net.has_prev) == 1.0)
        # the semantic embedding reached the network at least once, and gradients flow to the PQC
        assert np.asarray(out.sem.emb_valid).any()

        def loss(p, tables, obs, sem, resets, carry0, action):  # arrays as arguments, not constants
            o, _ = policy.network_unroll(p, tables, obs, sem, resets, carry0, cfg)
            return jnp.mean(policy.log_prob(o.mean, o.log_std, action)) + jnp.mean(o.value)

        g = jax.jit(jax.grad(loss))(params, tables, obs, out.sem, resets, carry0.net, out.action)
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(g))
        assert float(jnp.max(jnp.abs(g["encoder"]["weights"]))) > 0
        assert float(jnp.max(jnp.abs(g["sem_proj"]["w"]))) > 0


def test_init_heads_and_zero_embedding():
    params = init_j(jax.random.key(0), SYNC_CFG, E_IN)
    np.testing.assert_allclose(np.exp(np.asarray(params["log_std"])), [0.1, 0.05], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(params["pi"]["l2"]["b"]), [0.5, 0.0])
    tables = semantic.synthetic_tables(7, k=8, embed_in_dim=E_IN)
    emb = jax.jit(policy.semantic_embedding)
    so = semantic.SemanticOut(*(jnp.asarray(x) for x in (2, False, False, False, False, False)))
    np.testing.assert_array_equal(np.asarray(emb(params, tables, so)), 0.0)  # cold start: exactly 0
    e = np.asarray(emb(params, tables, so._replace(emb_valid=jnp.asarray(True))))
    assert e.shape == (256,) and np.any(e != 0)


def test_deterministic_act_uses_the_mean():
    cfg = SYNC_CFG
    params = init_j(jax.random.key(0), cfg, E_IN)
    tables = semantic.synthetic_tables(7, k=8, embed_in_dim=E_IN)
    obs = random_obs(np.random.default_rng(1), 1, 2)[0]
    carry = policy.init_carry(cfg, (2,))
    act = policy.jit_act_batch(cfg, True)
    _, out = act(params, tables, carry, obs, jnp.ones(2, bool), jax.random.key(0))
    _, out2 = act(params, tables, carry, obs, jnp.ones(2, bool), jax.random.key(1))
    np.testing.assert_array_equal(np.asarray(out.action), np.asarray(out2.action))  # no sampling
    # the log-density peaks at the mean: -sum(log std) - log(2 pi) only there
    want = -np.sum(np.asarray(params["log_std"])) - math.log(2 * math.pi)
    np.testing.assert_allclose(np.asarray(out.log_prob), want, rtol=1e-6)


def test_shield_filters_the_executed_command_only():
    cfg = replace(SYNC_CFG, agent={"scan_fusion_scans": 2, "action_dist": "tanh", "init_action_mean": [1.5, 0.0]},
                  semantic={"mode": "off"})  # sync would hold the last (zero) command on a first step
    on = replace(cfg, agent={"shield": True})
    params = init_j(jax.random.key(0), cfg, E_IN)
    tables = semantic.synthetic_tables(7, k=8, embed_in_dim=E_IN)
    obs = random_obs(np.random.default_rng(1), 1, 4)[0]
    obs = obs.at[:, :720].set(0.8)  # obstacles all round at 0.8 m: 1.5 m/s ahead is not admissible
    carry = policy.init_carry(cfg, (4,))
    _, off_out = policy.jit_act_batch(cfg, True)(params, tables, carry, obs, jnp.ones(4, bool), jax.random.key(0))
    _, on_out = policy.jit_act_batch(on, True)(params, tables, carry, obs, jnp.ones(4, bool), jax.random.key(0))
    want = jax.jit(shield.filter_batch, static_argnums=(2, 3))(obs_layout.scan(off_out.obs_net), off_out.action_exec,
                                                               on.sim.max_v_mps, on.sim.max_w_radps)  # eager: ~100 compiles
    np.testing.assert_allclose(np.asarray(on_out.action_exec), np.asarray(want), atol=1e-6)
    # what PPO stores is the policy's own sample and its density
    np.testing.assert_array_equal(np.asarray(on_out.action), np.asarray(off_out.action))
    np.testing.assert_array_equal(np.asarray(on_out.log_prob), np.asarray(off_out.log_prob))
    assert np.abs(np.asarray(on_out.action_exec) - np.asarray(off_out.action_exec)).max() > 1e-3
    # the flag marks exactly the envs whose command the shield changed; without it, none
    changed = np.any(np.asarray(on_out.action_exec) != np.asarray(off_out.action_exec), axis=-1)
    np.testing.assert_array_equal(np.asarray(on_out.shielded), changed)
    assert changed.any() and not np.asarray(off_out.shielded).any()
    # nothing within reach (all rays at 20 m): the policy's own command passes, unflagged
    far = obs.at[:, :720].set(20.0)
    _, off_far = policy.jit_act_batch(cfg, True)(params, tables, carry, far, jnp.ones(4, bool), jax.random.key(0))
    _, on_far = policy.jit_act_batch(on, True)(params, tables, carry, far, jnp.ones(4, bool), jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(on_far.action_exec), np.asarray(off_far.action_exec))
    assert not np.asarray(on_far.shielded).any()


def test_clearance_input_is_the_shields_grid_and_replays():
    """agent.clearance_input: the network observation carries the grid's arc clearances of the
    fused scan after the odometry, the LSTM reads 63 more inputs, the shield reusing them
    executes what it computes alone, and the learner's replay of the stored observations
    reproduces the rollout (ratio 1)."""
    base = replace(SYNC_CFG, agent={"scan_fusion_scans": 2, "action_dist": "tanh", "init_action_mean": [1.5, 0.0],
                                    "shield": True}, semantic={"mode": "off"})
    cfg = replace(base, agent={"clearance_input": True})
    assert policy.lstm_input_dim(cfg) == policy.lstm_input_dim(base) + shield.NV * shield.NW
    params = init_j(jax.random.key(0), cfg, E_IN)
    tables = semantic.synthetic_tables(7, k=8, embed_in_dim=E_IN)
    t_len, b = 6, 3
    obs = np.array(random_obs(np.random.default_rng(2), t_len, b))
    obs[:, :, :720] = np.where(obs[:, :, :720] > 0, 0.5 + obs[:, :, :720] / 10, obs[:, :, :720])  # obstacles near
    obs = jnp.asarray(obs)
    resets = jnp.zeros((t_len, b), bool).at[0].set(True)
    carry0 = policy.init_carry(cfg, (b,))
    _, out = jit_rollout(cfg)(params, tables, obs, resets, carry0, jax.random.key(1))
    o = np.asarray(out.obs_net)
    assert o.shape == (t_len, b, obs_layout.OBS_SIZE + shield.NV * shield.NW)
    grid = jax.jit(jax.vmap(jax.vmap(lambda s: shield.grid_clearance_m(s, 2.0, 1.0))))(jnp.asarray(o[..., :720]))
    np.testing.assert_allclose(o[..., obs_layout.OBS_SIZE:], np.asarray(grid), atol=1e-6)
    assert (o[..., obs_layout.OBS_SIZE:] < policy.CLEARANCE_SCALE_M).any()  # something is near
    # the shield with the stored clearances executes what the shield alone picks on the same scan
    f = jax.jit(jax.vmap(jax.vmap(lambda s, c: shield.filter_command(s, c, 2.0, 1.0))))
    want = f(jnp.asarray(o[..., :720]), policy.command(out.action, cfg))
    np.testing.assert_allclose(np.asarray(out.action_exec), np.asarray(want), atol=1e-6)
    assert np.asarray(out.shielded).any()
    net, _, lp = jit_replay(cfg)(params, tables, out.obs_net, out.sem, resets, carry0.net, out.action)
    np.testing.assert_allclose(np.asarray(lp), np.asarray(out.log_prob), atol=1e-5)
    # the input matters: other clearances give other actions
    moved = out.obs_net.at[..., obs_layout.OBS_SIZE:].set(0.0)
    net2, _, _ = jit_replay(cfg)(params, tables, moved, out.sem, resets, carry0.net, out.action)
    assert np.abs(np.asarray(net2.mean) - np.asarray(net.mean)).max() > 1e-6


def test_rollout_traces_fusion_and_network_step_once(tiny_train, monkeypatch):
    """The rollout calls the fusion and the network step three times at the same shapes (acting,
    the truncated episodes' final value, the bootstrap value): jitted, each is traced once
    (unjitted, three times: ~2.5 s of the full-QSNE chunk's trace)."""
    from qsne_jax.agent import scan_fusion
    from qsne_jax.train import ppo
    from qsne_jax.train.loop import Trainer

    cfg = paper_config(tiny_train + ["agent.scan_fusion_scans=3", "agent.shield=true"])
    trainer = Trainer(cfg, [0])
    ts = trainer.state_template()
    calls = {"fusion": 0, "network": 0}

    def counted(name, f):
        def g(*a, **k):
            calls[name] += 1
            return f(*a, **k)
        return g

    monkeypatch.setattr(scan_fusion, "step", counted("fusion", scan_fusion.step))
    monkeypatch.setattr(policy, "network_step", counted("network", policy.network_step))
    jax.clear_caches()  # an earlier test may have traced them at these shapes
    jax.jit(lambda ts: ppo.rollout(ts.params, ts.runner, cfg, trainer.auto, trainer.tables)).trace(ts)
    assert calls == {"fusion": 1, "network": 1}


class _Unreadable:
    """A config section the agent must never read."""

    def __getattr__(self, name):
        raise AssertionError(f"the agent read a section that is not its own (.{name})")


def test_the_agent_reads_only_its_sections():
    """Acting and replaying on a Config whose learner, world and logging sections cannot be
    read gives what the agent's own sections give (config.agent_sections)."""
    import dataclasses

    from qsne_jax.config import agent_sections

    base = replace(SYNC_CFG, agent={"scan_fusion_scans": 2, "clearance_input": True, "shield": True})
    cfg = dataclasses.replace(base, **{s: _Unreadable() for s in ("world", "degrade", "ppo", "curriculum", "log",
                                                                  "baseline", "td3")})
    params = policy.init(jax.random.key(0), cfg, E_IN)
    want = policy.init(jax.random.key(0), agent_sections(base), E_IN)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), params, want))
    tables = semantic.synthetic_tables(7, k=8, embed_in_dim=E_IN)
    obs = random_obs(np.random.default_rng(1), 1, 2)[0]
    carry = policy.init_carry(cfg, (2,))
    _, out = policy.jit_act_batch(cfg, True)(params, tables, carry, obs, jnp.ones(2, bool), jax.random.key(0))
    _, ref = policy.jit_act_batch(agent_sections(base), True)(params, tables, carry, obs, jnp.ones(2, bool),
                                                              jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(out.action), np.asarray(ref.action))
