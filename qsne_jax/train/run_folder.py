"""Run folders: what a training run leaves on disk, and reading it back.

A run folder holds
  ``config.json``                  the resolved config (``config.to_dict``; read back with
                                   ``config.from_stored``, which fills keys added since)
  ``seeds.json``                   the list of seeds, in the order of the stacked params' axis 0
  ``checkpoints/ckpt_<update>.npz`` the training state (``train/checkpoint.py``)
  ``train.mcap``                   one ``/train/seed<s>/metrics`` message per update and seed; a
                                   resumed run writes ``train_resumed_<update>.mcap`` beside it
                                   (``logs/mcap_read.train_log_parts`` reads them as one log)
Evaluations, plots and recordings of the run are written beside these by their commands.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp

from qsne_jax.agent import policy
from qsne_jax.config import Config, from_stored, replace, to_dict
from qsne_jax.errors import QsneError
from qsne_jax.train import checkpoint, td3_loop


def create(run_dir: str | Path, cfg: Config, seeds: list[int]) -> Path:
    """A new run folder holding ``cfg`` and ``seeds``; refused where another run's checkpoints
    are (a later resume would mix them)."""
    run_dir = Path(run_dir)
    if checkpoint.latest(run_dir) is not None:
        raise FileExistsError(f"{run_dir} already holds a run's checkpoints: continue it with "
                              f"--resume {run_dir}, or train into a new folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
    (run_dir / "seeds.json").write_text(json.dumps(seeds))
    return run_dir


def train_log_path(run_dir: str | Path, resumed_at_update: int | None = None) -> Path:
    """Where a run's training metrics go: ``train.mcap``, or for a run resumed at an update
    ``train_resumed_<update>.mcap`` (the earlier parts stay as they were written)."""
    name = "train.mcap" if resumed_at_update is None else f"train_resumed_{int(resumed_at_update)}.mcap"
    return Path(run_dir) / name


def load_run(run_dir: str | Path) -> tuple[Config, list[int]]:
    """(config, seeds) of a run folder."""
    run_dir = Path(run_dir)
    try:
        cfg = from_stored(json.loads((run_dir / "config.json").read_text()))
        seeds = json.loads((run_dir / "seeds.json").read_text())
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{run_dir} is not a run folder (no {e.filename})") from e
    return cfg, seeds


def load_params(run_dir: str | Path) -> tuple[Config, list[int], dict, int]:
    """(config, seeds, params stacked over seeds, update) from a run's latest checkpoint (for a
    TD3 run, the actor's)."""
    cfg, seeds = load_run(run_dir)
    last = checkpoint.latest(run_dir)
    if last is None:
        raise FileNotFoundError(f"{run_dir}: no checkpoint")
    if cfg.algorithm != "ppo":
        params, meta = td3_loop.load_actor(cfg, seeds, last)
        return cfg, seeds, jax.tree.map(jnp.asarray, params), int(meta["update"])
    # the params' shapes from the config alone (no env, no cache): the embedding width the
    # semantic projection was built for is read off the stored array
    sem = checkpoint.stored_shape(last, ".params['sem_proj']['w']")
    embed_in = sem[1] if sem else 1
    one = jax.eval_shape(lambda k: policy.init(k, cfg, embed_in), jax.random.key(0))
    template = jax.tree.map(lambda x: jax.ShapeDtypeStruct((len(seeds),) + x.shape, x.dtype), one)
    params, meta = checkpoint.load_subtree(last, ".params", template)
    return cfg, seeds, jax.tree.map(jnp.asarray, params), int(meta["update"])


def load_runs(run_dirs: list[str | Path]) -> tuple[Config, list[int], dict, int]:
    """``load_params`` of one or more run folders of one experiment (seeds trained in separate
    runs), their seeds and params concatenated on axis 0. The runs must agree on the config
    (``log``, which does not touch the params, aside) and the update; a seed may not repeat."""
    parts = [load_params(d) for d in run_dirs]
    cfg, _, _, update = parts[0]
    for d, (c, _, _, u) in zip(run_dirs[1:], parts[1:]):
        if replace(c, log=to_dict(cfg)["log"]) != cfg or u != update:
            raise QsneError(f"{d}: another config or update than {run_dirs[0]}; pool only runs of one experiment")
    seeds = [s for p in parts for s in p[1]]
    if len(set(seeds)) != len(seeds):
        raise QsneError(f"{[str(d) for d in run_dirs]}: seeds repeat across the runs: {seeds}")
    params = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[p[2] for p in parts])
    return cfg, seeds, params, update
