"""A corrected scan from the robot's own stream (the paper's second output, ``/scan_corrected``):
per ray, the degraded scan, its validity mask and the fused scan (agent/scan_fusion.py: the
robust median of the last 3 scans moved by odometry) -> a range for every ray.

Not the policy's decoder: a separate module, trained by supervised regression against the
clean scan (available in simulation) on recordings of layouts the mapping experiment never maps
(experiments/train_corrector.py), so its loss cannot touch the policy's and the policy's results
are unchanged. It reads no recurrent state: the fused scan is its memory (three scans).

Per-ray channels (720, 4), ranges clipped to RANGE_M (the mapping grid's max range, 15 m):
  raw range / RANGE_M (0 where null), raw valid, fused range / RANGE_M (0 where null), fused valid.
Trunk, all convolutions circular (ray 719 neighbours ray 0), stride 1:
  conv  kernel 9, 4 -> 32 channels, ReLU
  conv  kernel 9, 32 -> 32 channels, ReLU
  conv  kernel 1, 32 -> 1, sigmoid -> corrected range = RANGE_M * sigmoid (RANGE_M: nothing
        within the mapping range, read by the grid as a free ray with no hit).
Receptive field 17 rays (8.5 deg). Loss (``loss``): mean over every ray of
|corrected - min(clean, RANGE_M)| / RANGE_M, an L1 (robust to the rays no input can explain).

API (one scan; batch with ``jax.vmap(apply, in_axes=(None, 0, 0))``):
  init(key) -> params          {"conv1", "conv2", "out"}: each {"w", "b"}
  apply(params, raw_m (720,), fused_m (720,)) -> (720,) corrected ranges (m)
  loss(params, raw_m (B, 720), fused_m (B, 720), clean_m (B, 720)) -> ()
  save(path, params, meta) / load(path) -> (params, meta)
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import nn
from qsne_jax.agent.scan_conv import circular_conv
from qsne_jax.errors import QsneError

RANGE_M = 15.0
KERNEL = 9
WIDTH = 32
NUM_CHANNELS_IN = 4


def init(key: jax.Array) -> dict:
    def build(normal):
        return {"conv1": nn.dense_init(normal, KERNEL * NUM_CHANNELS_IN, WIDTH, scale=2**0.5),
                "conv2": nn.dense_init(normal, KERNEL * WIDTH, WIDTH, scale=2**0.5),
                "out": nn.dense_init(normal, WIDTH, 1, scale=0.1)}

    return nn.init_from_key(build, key)


def ray_channels(raw_m: jnp.ndarray, fused_m: jnp.ndarray) -> jnp.ndarray:
    """(720,) raw and fused ranges (null < 0) -> (720, 4) the module docstring's channels."""
    def two(r):
        ok = r >= 0.0
        return jnp.where(ok, jnp.minimum(r, RANGE_M) / RANGE_M, 0.0), ok.astype(jnp.float32)

    (r, rv), (f, fv) = two(raw_m), two(fused_m)
    return jnp.stack([r, rv, f, fv], axis=-1)


def apply(params: dict, raw_m: jnp.ndarray, fused_m: jnp.ndarray) -> jnp.ndarray:
    x = ray_channels(raw_m, fused_m)
    x = jax.nn.relu(circular_conv(params["conv1"], x, KERNEL, 1))
    x = jax.nn.relu(circular_conv(params["conv2"], x, KERNEL, 1))
    return RANGE_M * jax.nn.sigmoid(nn.dense_apply(params["out"], x)[:, 0])


def loss(params: dict, raw_m: jnp.ndarray, fused_m: jnp.ndarray, clean_m: jnp.ndarray) -> jnp.ndarray:
    pred = jax.vmap(apply, in_axes=(None, 0, 0))(params, raw_m, fused_m)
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
