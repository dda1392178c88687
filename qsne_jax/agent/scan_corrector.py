"""A corrected scan from the robot's own stream (the paper's second output, ``/scan_corrected``):
the last ``HISTORY`` degraded scans, moved into the current frame by odometry, and their robust
median (the policy's scan fusion) -> a range for every ray.

Not the policy's decoder: a separate module, trained by supervised regression against the
clean scan (available in simulation) on recordings of layouts the mapping experiment never maps
(experiments/train_corrector.py), so its loss cannot touch the policy's and the policy's results
are unchanged. Its memory is the scan history (agent/scan_fusion.py ``history``: each past scan's
points moved by the wheel odometry and binned back to rays), not a recurrent state: the fused
scan already pools three of those scans by a fixed rule, and the network sees each scan, so it
can weigh them where the rule is wrong (edges, where the neighbouring rays disagree; rays where
the three scans hold no exact reading and older ones do).

Per-ray channels (720, 2 HISTORY + 2), ranges clipped to RANGE_M (the mapping grid's max range,
15 m), null or no point read as 0 with its valid flag 0:
  each scan of the history (this one first): range / RANGE_M, valid;
  the fused scan (``scan_fusion.robust_median`` of the newest ``FUSED_SCANS``): range / RANGE_M, valid.
Trunk, all convolutions circular (ray 719 neighbours ray 0), stride 1:
  conv  kernel 9, 2 HISTORY + 2 -> 48 channels, ReLU
  conv  kernel 9, 48 -> 48, ReLU
  conv  kernel 5, 48 -> 48, ReLU
  conv  kernel 1, 48 -> 1: a correction (m) to the fused scan (``base_m``: RANGE_M where it has
        no reading), the sum clipped to [0, RANGE_M] (RANGE_M: nothing within the mapping range,
        read by the grid as a free ray with no hit). The last layer starts at 0, so an untrained
        corrector is the fused scan and training can only earn its keep against it.
Receptive field 21 rays (10.5 deg). Loss (``loss``): mean over every ray of
|corrected - min(clean, RANGE_M)| / RANGE_M, an L1 (robust to the rays no input can explain).

API (one scan; batch with ``jax.vmap(apply, in_axes=(None, 0))``):
  init(key) -> params          {"conv1", "conv2", "conv3", "out"}: each {"w", "b"}
  apply(params, scans_m (HISTORY, 720)) -> (720,) corrected ranges (m)
  fused(scans_m (HISTORY, 720)) -> (720,) the fused scan it reads (null < 0)
  correct_stream(params, scans_m (T, 720), vel_body (T, 2), dt_s) -> (T, 720): a recorded stream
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

RANGE_M = 15.0
HISTORY = 5
FUSED_SCANS = 3  # the policy's fusion (agent.scan_fusion_scans by default)
LAYERS = (("conv1", 9), ("conv2", 9), ("conv3", 5))
WIDTH = 48
NUM_CHANNELS_IN = 2 * HISTORY + 2


def init(key: jax.Array) -> dict:
    def build(normal):
        p, c_in = {}, NUM_CHANNELS_IN
        for name, k in LAYERS:
            p[name] = nn.dense_init(normal, k * c_in, WIDTH, scale=2**0.5)
            c_in = WIDTH
        p["out"] = nn.dense_init(normal, WIDTH, 1, scale=0.0)  # a correction of 0: the fused scan
        return p

    return nn.init_from_key(build, key)


def fused(scans_m: jnp.ndarray) -> jnp.ndarray:
    return scan_fusion.robust_median(scans_m[:FUSED_SCANS])


def ray_channels(scans_m: jnp.ndarray, fused_m: jnp.ndarray) -> jnp.ndarray:
    """(HISTORY, 720) scans (null < 0, no point +inf) and their (720,) ``fused`` scan ->
    (720, 2 HISTORY + 2) channels."""
    s = jnp.concatenate([scans_m, fused_m[None]], axis=0)
    ok = (s >= 0.0) & jnp.isfinite(s)
    r = jnp.where(ok, jnp.minimum(s, RANGE_M) / RANGE_M, 0.0)
    return jnp.stack([r, ok.astype(jnp.float32)], axis=-1).transpose(1, 0, 2).reshape(s.shape[1], -1)


def base_m(fused_m: jnp.ndarray) -> jnp.ndarray:
    """(720,) what the correction is added to: the fused scan clipped to RANGE_M, RANGE_M (no
    return) where its pool held no reading."""
    return jnp.where(fused_m >= 0.0, jnp.minimum(fused_m, RANGE_M), RANGE_M)


def apply(params: dict, scans_m: jnp.ndarray) -> jnp.ndarray:
    f = fused(scans_m)
    x = ray_channels(scans_m, f)
    for name, k in LAYERS:
        x = jax.nn.relu(circular_conv(params[name], x, k, 1))
    return jnp.clip(base_m(f) + nn.dense_apply(params["out"], x)[:, 0], 0.0, RANGE_M)


@functools.partial(jax.jit, static_argnames="dt_s")
def _correct_stream(params: dict, scans_m: jnp.ndarray, vel_body: jnp.ndarray, dt_s: float) -> jnp.ndarray:
    hist = scan_fusion.history_stream(scans_m, vel_body, HISTORY, dt_s)
    return jax.vmap(apply, in_axes=(None, 0))(params, hist)


def correct_stream(params: dict, scans_m, vel_body, dt_s: float) -> np.ndarray:
    """One recorded stream: (T, 720) degraded scans (null < 0) and (T, 2) odometry speeds
    (v_mps, w_radps), the first step starting the history -> (T, 720) corrected ranges (m)."""
    return np.asarray(_correct_stream(params, jnp.asarray(scans_m, jnp.float32), jnp.asarray(vel_body, jnp.float32),
                                      float(dt_s)))


def loss(params: dict, scans_m: jnp.ndarray, clean_m: jnp.ndarray) -> jnp.ndarray:
    pred = jax.vmap(apply, in_axes=(None, 0))(params, scans_m)
    return jnp.mean(jnp.abs(pred - jnp.minimum(clean_m, RANGE_M))) / RANGE_M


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
