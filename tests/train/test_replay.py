"""The replay ring against a brute-force reading of the full (unwrapped) streams."""

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.train import replay

CAP, ENVS, H, STEPS = 6, 2, 3, 9
FIRST = np.zeros((STEPS, ENVS), bool)
FIRST[0] = True
FIRST[4, 0] = True  # env 0's second episode starts at step 4
ENDED = np.zeros((STEPS, ENVS), bool)
ENDED[3, 0] = True  # ... because its first one ended at step 3 (a collision)


def _obs(t, e):
    return 10.0 * t + e


def _filled():
    buf = replay.init(CAP, ENVS, 1, 1)
    for t in range(STEPS):
        o = jnp.array([[_obs(t, e)] for e in range(ENVS)])
        buf = replay.insert(buf, o, o + 0.5, jnp.full(ENVS, float(t)), jnp.asarray(ENDED[t]), jnp.asarray(FIRST[t]),
                            jnp.asarray(ENDED[t]), o + 1000.0)
    return buf


def _expected_history(t, e, end):
    """pairs t-H+1 .. end (end = t - 1: o_t's history; end = t: o_{t+1}'s), masked before the
    episode of step t began and before the ring's oldest slot."""
    start = max(s for s in range(t + 1) if FIRST[s, e])
    oldest = STEPS - CAP
    rows = []
    for s in range(end - H + 1, end + 1):
        ok = s >= start and s >= oldest
        rows.append((_obs(s, e) if ok else 0.0, ok))
    return rows


def test_insert_wraps_and_keeps_the_newest():
    buf = _filled()
    assert int(buf.written) == STEPS and int(replay.size(buf)) == CAP - 1
    slots = [t % CAP for t in range(STEPS - CAP, STEPS)]
    np.testing.assert_array_equal(np.asarray(buf.obs[slots, 1, 0]), [_obs(t, 1) for t in range(STEPS - CAP, STEPS)])


def test_samples_match_the_streams_with_masked_histories():
    buf = _filled()
    b = jax.jit(lambda k: replay.sample(buf, k, 400, H))(jax.random.PRNGKey(0))
    seen = set()
    for i in range(400):
        e = int(round(float(b.obs[i, 0]))) % 10
        t = int(round(float(b.obs[i, 0]) - e)) // 10
        seen.add((t, e))
        assert STEPS - CAP <= t < STEPS - 1  # never the newest, never overwritten
        assert float(b.action[i, 0]) == _obs(t, e) + 0.5 and float(b.reward[i]) == t
        want_next = _obs(t, e) + 1000.0 if ENDED[t, e] else _obs(t + 1, e)
        assert float(b.next_obs[i, 0]) == want_next
        for hist, mask, end in ((b.hist_obs, b.hist_mask, t - 1), (b.next_hist_obs, b.next_hist_mask, t)):
            exp = _expected_history(t, e, end)
            np.testing.assert_array_equal(np.asarray(hist[i, :, 0]), [v for v, _ in exp])
            np.testing.assert_array_equal(np.asarray(mask[i]), [m for _, m in exp])
        # actions masked where observations are
        np.testing.assert_array_equal(np.asarray(b.hist_act[i, :, 0] != 0), np.asarray(b.hist_mask[i]))
    assert len(seen) == 2 * (CAP - 1)  # every sampleable (step, env)


def test_no_leak_across_the_episode_start():
    # env 0, step 5: its episode began at step 4, so of o_5's history (2, 3, 4) only step 4 is kept
    exp = _expected_history(5, 0, 4)
    assert [m for _, m in exp] == [False, False, True]
