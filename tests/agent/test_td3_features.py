"""The learned baselines' features read the agent's observation stack: the raw degraded scan
when fusion is off (hand-computed), the fused scan when it is on (a noisy reading and a null
ray of a still robot in a round room disappear), the grid clearances of that scan, and the
perceived-risk tracker fed the same fused scan."""

import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import encoders, policy, risk, shield, td3_features
from qsne_jax.config import load_config

RAW_STACK = ["agent.scan_fusion_scans=0", "agent.clearance_input=false", "ppo.shield_teacher_coef=0"]


def _obs(scan_m, odom=(1.0, 0.5, 0.2, 0.0, 0.0)):
    """(1, 725): one env's observation, a still robot by default (v = w = 0)."""
    return jnp.concatenate([jnp.asarray(scan_m, jnp.float32), jnp.asarray(odom, jnp.float32)])[None]


def _run(cfg, scans):
    """features of consecutive observations of one env, the first starting its episode."""
    carry = td3_features.init_carry(cfg, 1)
    out = []
    for t, s in enumerate(scans):
        carry, feat, cp, obs_net = td3_features.features(carry, _obs(s), jnp.array([t == 0]), cfg)
        out.append((np.asarray(feat[0]), np.asarray(obs_net[0])))
    return out


def test_raw_stack_by_hand():
    cfg = load_config("lstm_td3.toml", RAW_STACK)
    scan = np.linspace(0.5, 20.0, 720)
    scan[0], scan[10] = -1.0, 25.0  # a null ray and one beyond td3.scan_range_m (10 m)
    (feat, obs_net), = _run(cfg, [scan])
    assert feat.shape == (td3_features.size(cfg),) == (72 + 6,)
    want = np.minimum(scan[::10], 10.0) / 10.0
    want[0] = 1.0  # a null reads as the range cap, as the codes' robots report inf
    np.testing.assert_allclose(feat[:72], want, rtol=1e-6)
    np.testing.assert_allclose(feat[72:], np.asarray(encoders.odometry_features(obs_net[None, 720:725], cfg))[0],
                               rtol=1e-6)
    np.testing.assert_array_equal(obs_net[:720], scan.astype(np.float32))  # nothing fused


def test_fused_stack_drops_noise_and_fills_nulls():
    cfg = load_config("lstm_td3.toml")  # the shipped stack: 3 scans fused, clearances on
    room = np.full(720, 4.0)
    noisy = room.copy()
    noisy[0], noisy[10] = 9.0, -1.0  # a 5 m noise reading and a dropped ray
    _, (feat, obs_net) = _run(cfg, [room, noisy])
    assert feat.shape == (td3_features.size(cfg),) == (72 + 6 + policy.CLEARANCE_DIM,)
    np.testing.assert_allclose(obs_net[:720], 4.0)  # the fused scan is the room again
    np.testing.assert_allclose(feat[:72], 0.4, rtol=1e-6)  # raw would read 0.9 at ray 0 and 1.0 at ray 10
    clear = policy.clearance_features(shield.grid_clearance_m(jnp.full(720, 4.0), cfg.sim.max_v_mps,
                                                              cfg.sim.max_w_radps))
    np.testing.assert_allclose(feat[78:], np.asarray(clear), rtol=1e-6)


def test_risk_tracker_reads_the_fused_scan():
    open_m = np.full(720, 5.0)  # nothing within the tracker's r_max (2.26 m)
    ghost = open_m.copy()
    ghost[:3] = 1.0  # three noisy readings at 1 m: an obstacle in the raw scan, outliers once fused
    start = 72 + 6
    fused = load_config("risk_td3.toml")
    _, (feat, _) = _run(fused, [open_m, ghost])
    np.testing.assert_array_equal(feat[start + policy.CLEARANCE_DIM:], np.zeros(risk.K * 4))
    raw = load_config("risk_td3.toml", RAW_STACK)
    _, (feat, _) = _run(raw, [open_m, ghost])
    assert feat.shape == (start + risk.K * 4,)
    x_m = feat[start] * risk.R_MAX_M  # the riskiest obstacle's centroid, straight ahead at ~1 m
    assert abs(x_m - 1.0) < 0.05
