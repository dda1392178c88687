"""A corrected scan from the robot's own stream (the paper's second output, ``/scan_corrected``):
the last ``HISTORY`` degraded scans, moved into the current frame by odometry, and their robust
median (the policy's scan fusion) -> per ray, this scan's reading passed through, a corrected
range, or null: whichever it judges right.

Not the policy's decoder: a separate module, trained by supervised regression against the
clean scan (available in simulation) on recordings of layouts the mapping experiment never maps
(experiments/train_corrector.py), so its loss cannot touch the policy's and the policy's results
are unchanged. Its memory is the scan history (agent/scan_fusion.py ``history``: each past scan's
points moved by the wheel odometry and binned back to rays), not a recurrent state: the fused
scan already pools three of those scans by a fixed rule, and the network sees each scan, so it
can weigh them where the rule is wrong (edges, where the neighbouring rays disagree; rays where
the three scans hold no exact reading and older ones do).

Per-ray channels (720, 3 HISTORY + 2), ranges clipped to RANGE_M (the mapping grid's max range,
15 m), null or no point read as 0 with its valid flag 0:
  each scan of the history (this one first): range / RANGE_M, valid;
  the fused scan (``scan_fusion.robust_median`` of the newest ``FUSED_SCANS``): range / RANGE_M, valid;
  each scan's agreement with the fused scan: (range - fused) / TOL_M clipped to +-AGREE_CLIP
  (AGREE_CLIP where either has no reading). Ranges / RANGE_M put a 5 cm difference at 0.003,
  below what a small conv net resolves; this channel puts it at 1.
Trunk, all convolutions circular (ray 719 neighbours ray 0), stride 1:
  conv  kernel 9, 2 HISTORY + 2 -> 48 channels, ReLU
  conv  kernel 9, 48 -> 48, ReLU
  conv  kernel 5, 48 -> 48, ReLU
  conv  kernel 1, 48 -> 4:
        a correction (m) to the fused scan (``base_m``: RANGE_M where it has no reading), the sum
        clipped to [0, RANGE_M] (RANGE_M: nothing within the mapping range, read by the grid as a
        free ray with no hit): the corrected range;
        three logits, one per CHOICES: this scan's own reading, the corrected range, or null.
Receptive field 21 rays (10.5 deg).

The corrected scan (``apply``, ``/scan_corrected``) gives a range on every ray, and a flag
``kept`` on the rays to map. Ray by ray: where the softmax of the logits puts at least P_KEEP on
"reading" (only where this scan has one), the reading itself, kept; elsewhere the corrected
range, not kept. The two uses want different rays. An occupancy grid needs its hits in the right
cell more than it needs every ray: a hit a few cm off can land in the neighbouring 0.1 m cell, a
false wall beside the true one, and a single hit makes an unvisited cell occupied, while a ray
it skips costs only its share of a map that many scans fill (on two held-out parking routes a
random quarter of the clean rays mapped as well as all of them, F1 85.1 against 85.0 %); so the
grid maps the kept rays only (``kept_only``: the others null, as the degraded scan's nulls). A
noise-free reading is exact, which no regression through the fused scan is, so only the readings
the corrector passes through are kept: mapping its sure corrected ranges too (within TOL_M, half
the mapping grid's cell, at P_KEEP) kept more rays but mapped worse on the held-out layout (F1
with true poses, 2 routes per world: indoor 88.1 against 89.5 %, outdoor 88.2 / 89.3, parking
67.9 / 70.9, lab 93.8 / 94.8). A scan matcher needs many rays more than exact ones: it
correlates the whole scan with the map, and the kept rays (a sixth of them) leave its search
without a clear peak (Karto on a third of the rays drifted 0.4-5 m off on the mapping routes);
so it matches every ray. The head's third choice, "corrected" against "null", does not change
the output: it is the loss's label for the rays where the corrected range is right (within
TOL_M) and the reading is not, and train_corrector reports its share.
The last layer starts at 0 with the "corrected" logit 1 ahead: an untrained corrector's choice
is the fused scan on every ray (a corrected range, none of it kept), so training starts from
the rule that needs no learning.

Loss (``loss``), mean over every ray: |corrected - min(clean, RANGE_M)| / RANGE_M (an L1, robust
to the rays no input can explain) + CHOICE_WEIGHT x the cross-entropy of the logits against the
right choice: the reading if it is within TOL_M of the clean range, else the corrected range if
it is (held fixed there: the choice reports the error, it does not move it), else null. The
weight puts both terms' gradients per ray at the same scale (the L1's is 1 / RANGE_M).

API (one scan; batch with ``jax.vmap(apply, in_axes=(None, 0))``):
  init(key) -> params          {"conv1", "conv2", "conv3", "out"}: each {"w", "b"}
  predict(params, scans_m (HISTORY, 720)) -> ((720,) corrected ranges (m), every ray;
                                               (720, 3) logits of CHOICES, "reading" NO_READING_LOGIT where null)
  apply(params, scans_m (HISTORY, 720)) -> ((720,) the corrected scan (m, every ray), (720,) kept)
    = corrected_scan(scans_m[0], corrected, choose(logits)) of predict's (corrected, logits)
  kept_only(ranges_m, kept) -> the kept rays, NULL_RANGE_M elsewhere (what the grid maps)
  fused(scans_m (HISTORY, 720)) -> (720,) the fused scan it reads (null < 0)
  correct_stream(params, scans_m (T, 720), vel_body (T, 2), dt_s) -> ((T, 720), (T, 720)): apply
                                                                      along a recorded stream
  loss(params, scans_m (B, HISTORY, 720), clean_m (B, 720)) -> ()
  save(path, params, meta) / load(path) -> (params, meta)
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import nn, scan_fusion
from qsne_jax.agent.scan_conv import circular_conv
from qsne_jax.errors import QsneError
from qsne_jax.sim.degrade import NULL_RANGE_M

RANGE_M = 15.0
TOL_M = 0.05
CHOICE_WEIGHT = 1.0 / RANGE_M
CHOICES = ("reading", "corrected", "null")
# The corrected scan keeps a reading only where "reading" is this sure. Chosen on the held-out
# layout (world seed 3; train_corrector's validation layout, never mapped), lab and indoor, 2
# routes each, by map F1 with true poses: among 0.9, 0.97 and 0.99, the mean of the two worlds
# 91.3 / 92.2 / 91.7 % (indoor 89.6 / 89.5 / 88.1, lab 93.0 / 94.8 / 95.3). It was 0.97 too
# when the sure corrected ranges were kept as well (there the plain argmax kept one ray in
# eleven more than 5 cm off).
P_KEEP = 0.97
NO_READING_LOGIT = -1e9
HISTORY = 5
FUSED_SCANS = 3  # the policy's fusion (agent.scan_fusion_scans by default)
LAYERS = (("conv1", 9), ("conv2", 9), ("conv3", 5))
WIDTH = 48
AGREE_CLIP = 4.0  # |scan - fused| / TOL_M beyond this reads as "far"; also where either has no reading
NUM_CHANNELS_IN = 3 * HISTORY + 2


def init(key: jax.Array) -> dict:
    def build(normal):
        p, c_in = {}, NUM_CHANNELS_IN
        for name, k in LAYERS:
            p[name] = nn.dense_init(normal, k * c_in, WIDTH, scale=2**0.5)
            c_in = WIDTH
        p["out"] = nn.dense_init(normal, WIDTH, 4, scale=0.0)
        p["out"]["b"] = jnp.array([0.0, 0.0, 1.0, 0.0])  # correction 0, "corrected" ahead: the fused scan
        return p

    return nn.init_from_key(build, key)


def fused(scans_m: jnp.ndarray) -> jnp.ndarray:
    return scan_fusion.robust_median(scans_m[:FUSED_SCANS])


def ray_channels(scans_m: jnp.ndarray, fused_m: jnp.ndarray) -> jnp.ndarray:
    """(HISTORY, 720) scans (null < 0, no point +inf) and their (720,) ``fused`` scan ->
    (720, 3 HISTORY + 2) channels: per scan and the fused one, range / RANGE_M and valid; then
    per scan, its agreement with the fused scan."""
    s = jnp.concatenate([scans_m, fused_m[None]], axis=0)
    ok = (s >= 0.0) & jnp.isfinite(s)
    r = jnp.minimum(jnp.where(ok, s, 0.0), RANGE_M)
    per_scan = jnp.stack([r / RANGE_M, ok.astype(jnp.float32)], axis=-1).transpose(1, 0, 2).reshape(s.shape[1], -1)
    both = ok[:-1] & ok[-1]
    agree = jnp.where(both, jnp.clip((r[:-1] - r[-1]) / TOL_M, -AGREE_CLIP, AGREE_CLIP), AGREE_CLIP)
    return jnp.concatenate([per_scan, agree.T], axis=-1)


def base_m(fused_m: jnp.ndarray) -> jnp.ndarray:
    """(720,) what the correction is added to: the fused scan clipped to RANGE_M, RANGE_M (no
    return) where its pool held no reading."""
    return jnp.where(fused_m >= 0.0, jnp.minimum(fused_m, RANGE_M), RANGE_M)


def predict(params: dict, scans_m: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    f = fused(scans_m)
    x = ray_channels(scans_m, f)
    for name, k in LAYERS:
        x = jax.nn.relu(circular_conv(params[name], x, k, 1))
    out = nn.dense_apply(params["out"], x)
    has_reading = (scans_m[0] >= 0.0) & jnp.isfinite(scans_m[0])
    # -inf would make the loss's gradient NaN; this is as good for the softmax and the argmax
    logits = out[:, 1:].at[:, 0].set(jnp.where(has_reading, out[:, 1], NO_READING_LOGIT))
    return jnp.clip(base_m(f) + out[:, 0], 0.0, RANGE_M), logits


def choose(logits: jnp.ndarray) -> jnp.ndarray:
    """(..., 3) logits -> (...) index into CHOICES: the choice the softmax puts at least P_KEEP
    on, else 2 (null)."""
    sure = jnp.max(jax.nn.softmax(logits, axis=-1), axis=-1) >= P_KEEP
    return jnp.where(sure, jnp.argmax(logits, axis=-1), 2)


def corrected_scan(reading_m: jnp.ndarray, corrected_m: jnp.ndarray, choice: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """This scan's (...) readings, ``predict``'s corrected ranges and ``choose``'s choices -> the
    corrected scan (m): the reading where it is chosen, else the corrected range; and (...) kept,
    where the reading was chosen."""
    reading = choice == 0
    return jnp.where(reading, jnp.minimum(reading_m, RANGE_M), corrected_m), reading


def kept_only(ranges_m, kept) -> np.ndarray:
    """The corrected scan's (...) ranges on its kept rays, NULL_RANGE_M on the others (host
    arrays): what an occupancy grid maps."""
    return np.where(kept, np.asarray(ranges_m, np.float32), np.float32(NULL_RANGE_M))


def apply(params: dict, scans_m: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    corrected_m, logits = predict(params, scans_m)
    return corrected_scan(scans_m[0], corrected_m, choose(logits))


@functools.partial(jax.jit, static_argnames="dt_s")
def _correct_stream(params: dict, scans_m: jnp.ndarray, vel_body: jnp.ndarray, dt_s: float) -> jnp.ndarray:
    hist = scan_fusion.history_stream(scans_m, vel_body, HISTORY, dt_s)
    return jax.vmap(apply, in_axes=(None, 0))(params, hist)


def correct_stream(params: dict, scans_m, vel_body, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One recorded stream: (T, 720) degraded scans (null < 0) and (T, 2) odometry speeds
    (v_mps, w_radps), the first step starting the history -> ``apply``'s (T, 720) corrected scans
    (m) and (T, 720) kept flags."""
    ranges, kept = _correct_stream(params, jnp.asarray(scans_m, jnp.float32), jnp.asarray(vel_body, jnp.float32),
                                   float(dt_s))
    return np.asarray(ranges), np.asarray(kept)


def loss(params: dict, scans_m: jnp.ndarray, clean_m: jnp.ndarray) -> jnp.ndarray:
    corrected_m, logits = jax.vmap(predict, in_axes=(None, 0))(params, scans_m)
    clean_c = jnp.minimum(clean_m, RANGE_M)
    err_m = jnp.abs(corrected_m - clean_c)
    reading_ok = jnp.abs(jnp.minimum(scans_m[:, 0], RANGE_M) - clean_c) < TOL_M  # a null (-1) never is
    right = jax.lax.stop_gradient(jnp.where(reading_ok, 0, jnp.where(err_m < TOL_M, 1, 2)))
    logp = jax.nn.log_softmax(logits, axis=-1)
    ce = -jnp.take_along_axis(logp, right[..., None], axis=-1)[..., 0]
    return jnp.mean(err_m) / RANGE_M + CHOICE_WEIGHT * jnp.mean(ce)


def save(path: str | Path, params: dict, meta: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flat = {f"{layer}/{k}": np.asarray(v) for layer, d in params.items() for k, v in d.items()}
    np.savez(path, __meta__=np.array(json.dumps(meta)), **flat)
    return path


def load(path: str | Path) -> tuple[dict, dict]:
    path = Path(path)
    if not path.is_file():
        raise QsneError(f"scan corrector not found: {path} (experiments/train_corrector.py writes one)")
    with np.load(path) as z:
        meta = json.loads(str(z["__meta__"]))
        params: dict = {}
        for name in z.files:
            if name != "__meta__":
                layer, k = name.split("/")
                params.setdefault(layer, {})[k] = jnp.asarray(z[name])
    want = jax.eval_shape(init, jax.random.PRNGKey(0))
    if jax.tree.map(lambda a: a.shape, want) != jax.tree.map(lambda a: a.shape, params):
        raise QsneError(f"{path}: not a scan corrector of this shape")
    return params, meta
