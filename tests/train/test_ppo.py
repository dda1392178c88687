"""PPO pieces: GAE against a hand-computed example, the replayed ratio is exactly 1 before any
update, and a couple of updates on a tiny world stay finite."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import policy, semantic
from qsne_jax.config import ConfigError, replace
from qsne_jax.train import ppo
from qsne_jax.train.loop import Trainer
from conftest import paper_config



def test_gae_hand_computed():
    g, lam = 0.9, 0.5
    # one env, 4 steps: step 1 truncates (bootstrap from V(final)=2), step 3 terminates
    r = np.array([1.0, 2.0, 0.0, 3.0])
    v = np.array([0.5, 1.0, 1.5, 2.5])
    term = np.array([False, False, False, True])
    trunc = np.array([False, True, False, False])
    v_final = np.array([0.0, 2.0, 0.0, 0.0])
    last = 7.0  # unused: the last step terminated
    # by hand: next values [1.0, 2.0 (final), 2.5, 0]
    d0 = 1 + g * 1.0 - 0.5
    d1 = 2 + g * 2.0 - 1.0
    d2 = 0 + g * 2.5 - 1.5
    d3 = 3 + 0 - 2.5
    a3 = d3
    a2 = d2 + g * lam * a3
    a1 = d1  # episode boundary after step 1
    a0 = d0 + g * lam * a1
    want = np.array([a0, a1, a2, a3])
    adv, ret = ppo.gae(*(jnp.asarray(x)[:, None] for x in (r, v, term, trunc, v_final)), jnp.array([last]), g, lam)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), want, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret[:, 0]), want + v, rtol=1e-6)
    # no episode end: the last step bootstraps from last_value
    adv2, _ = ppo.gae(jnp.ones((2, 1)), jnp.zeros((2, 1)), jnp.zeros((2, 1), bool), jnp.zeros((2, 1), bool),
                      jnp.zeros((2, 1)), jnp.array([10.0]), g, lam)
    np.testing.assert_allclose(np.asarray(adv2[:, 0]), [1 + g * lam * (1 + g * 10), 1 + g * 10], rtol=1e-6)


@pytest.fixture(scope="module")
def trainer(tiny_train):
    return Trainer(paper_config(tiny_train), [0, 1])


def test_two_updates_finite_and_ratio_one_first(trainer):
    ts = trainer.init()
    # one update, twice, in the program the run loop compiles for TINY_TRAIN (chunks of 2,
    # test_loop, test_cells and test_cli find it in the compilation cache), and a full chunk of 2
    ts1, m1 = trainer.run_updates(ts, 1)
    ts2, m2 = trainer.run_updates(ts1, 1)
    both, m = trainer.run_updates(ts, 2)
    assert list(trainer._chunks) == [2]  # one program for a full and a short chunk
    assert m1["loss_total"].shape == (2, 1) and m["loss_total"].shape == (2, 2)  # (seeds, updates)
    # a short chunk runs exactly its updates: the same states and metrics as the full one
    for a, b in zip(jax.tree.leaves(ts2), jax.tree.leaves(both)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for k in m:
        np.testing.assert_array_equal(np.concatenate([np.asarray(m1[k]), np.asarray(m2[k])], axis=1), np.asarray(m[k]), err_msg=k)
    m = jax.tree.map(np.asarray, m)
    # every sample of the first minibatch of the first epoch, in both updates (the second
    # starts mid-episode from a non-zero LSTM carry): the replay reproduces the rollout
    assert np.all(m["first_minibatch_ratio_max_dev"] < 1e-5), m["first_minibatch_ratio_max_dev"]
    for k in ("loss_total", "loss_policy", "loss_value", "loss_recon", "entropy", "approx_kl", "clip_frac", "grad_norm"):
        assert np.isfinite(m[k]).all(), k
    assert np.all(m["step"][:, -1] == 2 * 4 * 8) and np.all(ts2.update == 2)
    for leaf in jax.tree.leaves(ts2.params):
        assert np.isfinite(np.asarray(leaf)).all()
    # params moved, and the two seeds differ
    p0 = jax.tree.leaves(ts.params)[0]
    p2 = jax.tree.leaves(ts2.params)[0]
    assert not np.allclose(np.asarray(p0), np.asarray(p2))
    assert not np.allclose(np.asarray(p2[0]), np.asarray(p2[1]))
    # the recon term is in r_max units: O(0.1) at init, not ~100x the policy loss
    assert m["loss_recon"][0, 0] < 1.0
    # no teacher configured: nothing is marked for it, and no teacher term
    assert np.all(m["teacher_rate"] == 0) and np.all(m["loss_teacher"] == 0)
    # without scan fusion the policy reads the degraded scan: about half its rays are null
    assert np.all((m["scan_null_rate"] > 0.4) & (m["scan_null_rate"] < 0.6)), m["scan_null_rate"]


def test_minibatches_must_divide_envs():
    with pytest.raises(ConfigError, match="divisible"):
        paper_config(["ppo.num_envs=6", "ppo.num_minibatches=4"])


@pytest.fixture(scope="module")
def curriculum_fusion(tiny_train):
    """One 4-seed trainer with a curriculum and scan fusion, and two updates of it: the two tests
    below read different parts of it (one compiled program instead of two)."""
    cfg = paper_config(tiny_train + ["curriculum.enabled=true", "curriculum.start_max_m=4.0",
                                          "curriculum.step_m=2.5", "curriculum.advance_success=0.5",
                                          "curriculum.min_episodes=3", "world.start_goal_max_m=8.0",
                                          "agent.scan_fusion_scans=3", "ppo.epochs=1", "ppo.num_minibatches=1"])
    tr = Trainer(cfg, [0, 1, 2, 3])
    ts = tr.init()
    _, m = tr.run_updates(ts, 2)
    return cfg, tr, ts, jax.tree.map(np.asarray, m)


def test_curriculum_advances_on_success_and_stops_at_the_world_max(curriculum_fusion):
    """The cap grows by step_m for the seeds whose latest min_episodes finished episodes met
    advance_success, never past world.start_goal_max_m, and new episodes are
    drawn under each env's own cap."""
    cfg, tr, ts, m = curriculum_fusion
    level = np.asarray(ts.runner.env.pipeline_state.goal_max_m)
    assert level.shape == (4, cfg.ppo.num_envs) and np.all(level == 4.0)
    # seed 0: succeeded; 1: too few episodes (yet); 2: below the bar; 3: no episode ended (NaN)
    succ = jnp.array([0.6, 1.0, 0.4, jnp.nan])
    eps = jnp.array([3.0, 2.0, 10.0, 0.0])
    level = lambda r: np.asarray(r.env.pipeline_state.goal_max_m)[:, 0]
    r = ppo.advance_curriculum(ts.runner, succ, eps, cfg)
    np.testing.assert_array_equal(level(r), [6.5, 4.0, 4.0, 4.0])
    np.testing.assert_allclose(np.asarray(r.curriculum_counts), [[0, 0], [2, 2], [10, 4], [0, 0]], atol=1e-6)
    # seed 1's tally reaches min_episodes over two rollouts (4 episodes, all goals)
    r = ppo.advance_curriculum(r, succ, eps, cfg)
    np.testing.assert_array_equal(level(r), [8.0, 6.5, 4.0, 4.0])
    # at the world max the cap stays, whatever the tally
    r = ppo.advance_curriculum(r, succ, eps, cfg)
    np.testing.assert_array_equal(level(r), [8.0, 6.5, 4.0, 4.0])
    # the window holds the latest 3 episodes: seed 2's 10 at 40 % shrink to 2 (0.8 goals) beside
    # one new goal, 1.8 of 3 >= 50 %: it rises (a tally of all 11 episodes, 5 goals, would not)
    r = ppo.advance_curriculum(r, jnp.array([jnp.nan, jnp.nan, 1.0, jnp.nan]), jnp.array([0.0, 0.0, 1.0, 0.0]), cfg)
    np.testing.assert_array_equal(level(r), [8.0, 6.5, 6.5, 4.0])
    np.testing.assert_allclose(np.asarray(r.curriculum_counts)[2], [0.0, 0.0], atol=1e-6)
    # resets under the cap: distances in [min(3, cap / 2), cap] (the world's range once at the max)
    env = tr.env
    keys = jax.random.split(jax.random.PRNGKey(3), 256)
    reset = jax.jit(jax.vmap(env.reset, (0, None)))  # one compile for both caps (eager vmap: ~10 s)
    for cap, (lo, hi) in ((4.0, (2.0, 4.0)), (8.0, (3.0, 8.0))):
        s = reset(keys, jnp.float32(cap))
        d = np.linalg.norm(np.asarray(s.info["goal"]) - np.asarray(s.info["pose"])[:, :2], axis=1)
        assert np.mean((d >= lo - 1e-4) & (d <= hi + 1e-4)) > 0.9, (cap, d.min(), d.max())
        assert np.all(np.asarray(s.pipeline_state.goal_max_m) == cap)
    # the trainer logs the cap it trained under
    np.testing.assert_array_equal(m["curriculum_goal_max_m"][:, 0], 4.0)



def test_fused_scan_is_stored_and_replayed(curriculum_fusion):
    """With scan fusion the rollout stores the fused observation (the fusion state is not part
    of the replay), so the learner's replay still reproduces the rollout exactly (ratio 1), and
    the stored scans are the fused ones: fewer nulls than the ~50 % of the degraded scan."""
    cfg, tr, ts, m = curriculum_fusion
    assert np.all(m["first_minibatch_ratio_max_dev"] < 1e-5), m["first_minibatch_ratio_max_dev"]
    assert np.isfinite(m["loss_total"]).all()
    assert np.all(m["scan_null_rate"] < 0.05), m["scan_null_rate"]  # the stored observations' nulls


def _tiny_inputs(cfg, t_len: int, b: int, seed: int):
    """A numpy rng, synthetic semantic tables, params of ``cfg`` and (T, B, 725) observations
    for the hand-computed loss checks."""
    rng = np.random.default_rng(seed)
    tables = semantic.synthetic_tables(7, k=8, embed_in_dim=12)
    params = jax.jit(policy.init, static_argnums=(1, 2))(jax.random.key(seed), cfg, 12)
    obs = np.concatenate([rng.uniform(0.5, 10.0, (t_len, b, 720)), rng.normal(0, 3, (t_len, b, 5))], -1).astype(np.float32)
    return rng, tables, params, obs


def test_shield_teacher_term_by_hand():
    """loss_fn with ppo.shield_teacher_coef = c is the loss without it plus c times the mean over
    all steps of mask * sum(((command(mean) - target) / (hi - lo))^2), computed here with numpy
    from the replayed means; its gradient pulls the command towards the target."""
    small = {"encoder": "mlp", "lstm_size": 16, "head_hidden": 8, "decoder_hidden": 16, "action_dist": "tanh",
             "init_action_mean": (0.5, 0.0), "scan_fusion_scans": 2}
    cfg0 = replace(paper_config(), agent=small, semantic={"mode": "off"})
    cfg = replace(cfg0, ppo={"shield_teacher_coef": 0.7})
    t_len, b = 5, 2
    rng, tables, params, obs = _tiny_inputs(cfg, t_len, b, 0)
    zeros = jnp.zeros((t_len, b), bool)
    sem = semantic.SemanticOut(jnp.zeros((t_len, b), jnp.int32), zeros, zeros, zeros, zeros, zeros)
    shielded = rng.uniform(size=(t_len, b)) < 0.5
    shielded[0, 0], shielded[1, 0] = True, False
    executed = rng.uniform([0.0, -1.0], [2.0, 1.0], (t_len, b, 2)).astype(np.float32)
    traj = ppo.Transition(
        obs=jnp.asarray(obs), reset=zeros.at[0].set(True), sem=sem,
        action=jnp.asarray(rng.normal(0, 0.3, (t_len, b, 2)), jnp.float32),
        log_prob=jnp.zeros((t_len, b)), value=jnp.zeros((t_len, b)), reward=jnp.zeros((t_len, b)),
        terminated=zeros, truncated=zeros, final_value=jnp.zeros((t_len, b)),
        clean_scan=jnp.asarray(rng.uniform(0.5, 10.0, (t_len, b, 720)), jnp.float32),
        shielded=zeros, teacher_cmd=jnp.asarray(executed), teacher_mask=jnp.asarray(shielded))
    adv = jnp.asarray(rng.normal(size=(t_len, b)), jnp.float32)
    ret = jnp.asarray(rng.normal(size=(t_len, b)), jnp.float32)
    carry0 = policy.init_net_carry(cfg, (b,))
    loss = jax.jit(ppo.loss_fn, static_argnames="cfg")
    total0, st0 = loss(params, tables, carry0, traj, adv, ret, cfg=cfg0)
    total, st = loss(params, tables, carry0, traj, adv, ret, cfg=cfg)
    out, _ = policy.network_unroll(params, tables, traj.obs, sem, traj.reset, carry0, cfg)
    mu = np.asarray(out.mean, np.float64)
    lo, hi = np.array([0.0, -1.0]), np.array([2.0, 1.0])
    cmd = lo + (hi - lo) * (np.tanh(mu) + 1) / 2
    want = np.mean(shielded * np.sum(((cmd - executed) / (hi - lo)) ** 2, -1))
    assert want > 0
    np.testing.assert_allclose(float(st["loss_teacher"]), want, rtol=1e-5)
    np.testing.assert_allclose(float(total) - float(total0), 0.7 * want, rtol=1e-4, atol=1e-6)
    assert float(st0["loss_teacher"]) == 0.0
    # nothing shielded: no teacher term
    _, st_none = loss(params, tables, carry0, traj._replace(teacher_mask=zeros), adv, ret, cfg=cfg)
    assert float(st_none["loss_teacher"]) == 0.0
    # a gradient step on the teacher term alone moves the shielded step's command towards the
    # executed one (squared gap shrinks)
    def teacher(p):
        o, _ = policy.network_unroll(p, tables, traj.obs, sem, traj.reset, carry0, cfg)
        return jnp.mean(traj.teacher_mask * ppo.shield_teacher_error(o.mean, traj.teacher_cmd, cfg))

    g = jax.grad(teacher)(params)
    stepped = jax.tree.map(lambda x, d: x - 0.05 * d, params, g)
    assert float(teacher(stepped)) < float(teacher(params))


def test_teacher_targets_are_the_shields_replacement_of_the_deterministic_command():
    """Per rollout step, the teacher's target is shield.filter_command of the policy's
    deterministic command on the stored fused scan (whether or not the shield drives), and the
    mask marks where it differs; without the teacher, zeros."""
    from qsne_jax import obs_layout
    from qsne_jax.agent import shield

    cfg = paper_config(["agent.scan_fusion_scans=2", "agent.action_dist=tanh", "ppo.shield_teacher_coef=1.0"])
    rng = np.random.default_rng(3)
    s, b = 2, 3
    scan = rng.uniform(0.55, 0.9, (s, b, 720)).astype(np.float32)  # obstacles all round, close
    scan[1, 2] = 20.0  # one env with nothing in reach
    obs_net = jnp.asarray(np.concatenate([scan, np.zeros((s, b, 5), np.float32)], -1))
    mean = jnp.asarray(rng.normal(0, 1.0, (s, b, 2)), jnp.float32).at[:, :, 0].set(1.5)  # fast: inadmissible
    out = policy.ActOut(*([None] * 6), obs_net=obs_net, mean=mean, shielded=None)
    t = jax.jit(ppo.teacher_targets, static_argnums=1)(out, cfg)
    det = policy.command(mean, cfg)
    f = jax.jit(jax.vmap(jax.vmap(lambda sc, c: shield.filter_command(sc, c, 2.0, 1.0))))
    want = f(obs_layout.scan(obs_net), det)
    np.testing.assert_allclose(np.asarray(t["teacher_cmd"]), np.asarray(want), atol=1e-6)
    mask = np.asarray(t["teacher_mask"])
    np.testing.assert_array_equal(mask, np.any(np.asarray(want) != np.asarray(det), axis=-1))
    assert mask[0].all() and not mask[1, 2]
    none = ppo.teacher_targets(out, paper_config(["agent.scan_fusion_scans=2"]))
    assert not np.asarray(none["teacher_mask"]).any()


def test_loss_fn_against_a_hand_computation():
    """The composite PPO loss on a tiny batch, term by term with numpy from the replayed network
    outputs: clipped surrogate with normalised advantages (a max for the min, or a wrong clip,
    would differ), 0.5 (V - R)^2, the Gaussian entropy, the reconstruction MSE in r_max units,
    the coefficients of the config; steps held by a blocking semantic query are masked out."""
    from scipy import stats as sst

    cfg = replace(paper_config(), agent={"encoder": "mlp", "lstm_size": 16, "head_hidden": 8, "decoder_hidden": 16},
                  semantic={"mode": "off"},
                  ppo={"clip_eps": 0.2, "vf_coef": 0.7, "ent_coef": 0.03, "recon_coef": 0.4})
    t_len, b = 6, 2
    rng, tables, params, obs = _tiny_inputs(cfg, t_len, b, 5)
    zeros = jnp.zeros((t_len, b), bool)
    held = np.zeros((t_len, b), bool)
    held[2, 1] = held[4, 0] = True
    sem = semantic.SemanticOut(jnp.zeros((t_len, b), jnp.int32), zeros, jnp.asarray(held), zeros, zeros, zeros)
    reset = zeros.at[0].set(True)
    carry0 = policy.init_net_carry(cfg, (b,))
    out, _ = policy.network_unroll(params, tables, jnp.asarray(obs), sem, reset, carry0, cfg)
    mu, log_std = np.asarray(out.mean, np.float64), np.asarray(out.log_std, np.float64)
    action = mu + rng.normal(0, 0.5, mu.shape)
    # old log-probs: some ratios far outside [0.8, 1.2] on both sides, so the clip binds
    lp_now = sst.norm.logpdf(action, mu, np.exp(log_std)).sum(-1)
    old = lp_now + rng.choice([-0.6, -0.05, 0.0, 0.05, 0.6], (t_len, b))
    adv = rng.normal(size=(t_len, b))
    ret = rng.normal(size=(t_len, b))
    clean = rng.uniform(0.0, 30.0, (t_len, b, 720))
    traj = ppo.Transition(
        obs=jnp.asarray(obs), reset=reset, sem=sem, action=jnp.asarray(action, jnp.float32),
        log_prob=jnp.asarray(old, jnp.float32), value=jnp.zeros((t_len, b)), reward=jnp.zeros((t_len, b)),
        terminated=zeros, truncated=zeros, final_value=jnp.zeros((t_len, b)), clean_scan=jnp.asarray(clean, jnp.float32),
        shielded=zeros, teacher_cmd=jnp.zeros((t_len, b, 2)), teacher_mask=zeros)
    total, st = jax.jit(ppo.loss_fn, static_argnames="cfg")(params, tables, carry0, traj, jnp.asarray(adv, jnp.float32),
                                                           jnp.asarray(ret, jnp.float32), cfg=cfg)
    m = ~held
    ratio = np.exp(lp_now - old)
    a = (adv - adv[m].mean()) / np.sqrt(adv[m].var() + 1e-8)
    pg = -np.mean(np.minimum(ratio * a, np.clip(ratio, 0.8, 1.2) * a)[m])
    v = 0.5 * np.mean(((np.asarray(out.value) - ret) ** 2)[m])
    ent = np.sum(log_std + 0.5 * np.log(2 * np.pi * np.e))
    recon = np.mean(np.mean(((np.asarray(out.decoded_m) - clean) / 30.0) ** 2, -1)[m])
    assert np.mean(np.abs(ratio[m] - 1) > 0.2) > 0.2  # the clip is exercised
    np.testing.assert_allclose(float(st["loss_policy"]), pg, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(st["loss_value"]), v, rtol=1e-4)
    np.testing.assert_allclose(float(st["entropy"]), ent, rtol=1e-5)
    np.testing.assert_allclose(float(st["loss_recon"]), recon, rtol=1e-4)
    np.testing.assert_allclose(float(total), pg + 0.7 * v - 0.03 * ent + 0.4 * recon, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(st["clip_frac"]), np.mean((np.abs(ratio - 1) > 0.2)[m]), atol=1e-6)
