"""Peer check: Brax's own PPO trainer beside `qsne train`, on our env, at the same budget, on the
same evaluation trials, one after the other on this machine.

Both learn the NavEnv of one qsne config (world, degradation, rewards, goal distances) for the
same number of env steps; both are then scored on the same fixed trials (evaluate/trials.py:
trial i starts from env.reset(PRNGKey(TRIAL_KEY_BASE + i)); deterministic policy; an episode
ends at the goal, the first collision or env.horizon) at every evaluation point of training.

Brax side: ``brax.training.agents.ppo.train``, feed-forward, its default network factory
(tanh-Gaussian policy MLP 4x32, value MLP 5x256), ``normalize_observations=True``.
  env stack   VmapWrapper > EpisodeWrapper (episode_length = env.horizon) > BraxAutoReset
              (env/wrappers.py: fresh start/goal per episode, horizon ends count as truncation)
              > OurObservation (the observation our network reads: the fused scan, the config's
              goal input (the waypoint), the clearance input where configured; and the safety
              shield where ``agent.shield`` is on, so both sides drive under the same layer)
              > UnitActions (its [-1, 1]^2 actions mapped onto [0, v_max] x [-w_max, w_max]:
              raw, half its speed range would be clipped to standing still and it could never
              go faster than 1 m/s)
  PPO shape   the config's [ppo]: num_envs, unroll_length = rollout_steps, minibatches of
              num_envs / num_minibatches whole sequences, num_updates_per_batch = epochs, lr,
              gamma, gae_lambda, clip_eps, vf_coef, ent_coef, max_grad_norm (``brax_kwargs``);
              ``--brax-set key=value`` overrides any ppo.train keyword.
Budget: ceil(--steps / samples per update) updates, rounded up to ``--evals`` equal intervals;
both run exactly that. Wall seconds count from just before each trainer is built (env
construction, compilation and training; evaluation runs afterwards and is not counted). Our
side's times are the MCAP log stamps of the updates that end each chunk (train/loop.py).
Seeds (``--seeds 0-2``) run one after the other in this one process, Brax first then ours for
each. The persistent compilation cache is off in this script, so every seed of both trainers
compiles cold and the wall-clock curves include a full compile each time.

At equal wall-clock each side's success at time t is that of its latest evaluated snapshot
trained by t (its untrained policy before the first); ``equal_wall_clock`` compares the two on a
grid of times up to the shorter run's end, per seed and as the mean over seeds; ``segments``
gives the same comparison of the seed means exactly, one row per interval on which neither
changes.

    python experiments/peer_brax_ppo.py [--config configs/qsne.toml] [--steps 1000000]
        [--evals 10] [--trials 100] [--seeds 0] [--set key=value ...] [--brax-set key=value ...]
    python experiments/peer_brax_ppo.py --report experiments/results/peer_brax_ppo.json

Writes experiments/results/peer_brax_ppo.json (machine, load, config, budget, both curves per
seed, their means, the equal-wall-clock table and segments) and experiments/results/peer_brax_ppo.png; our
run folders are runs/peer_brax_ppo/qsne_seed<N>.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from brax import envs as brax_envs
from brax.envs.wrappers import training as brax_wrappers
from brax.training.agents.ppo import train as brax_ppo

from qsne_jax import obs_layout
from qsne_jax.agent import policy, scan_fusion
from qsne_jax.config import Config, SimConfig, load_config, parse_seeds, replace, to_dict
from qsne_jax.env.episodes import Controller
from qsne_jax.env import nav  # noqa: F401  (registers qsne_<world> with Brax's env registry)
from qsne_jax.env.wrappers import BraxAutoReset
from qsne_jax.evaluate.trials import TRIAL_KEY_BASE, evaluator
from qsne_jax.sim import geodesic
from qsne_jax.train.loop import env_split

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"


def _device_put_replicated(x, devices):
    """``x`` stacked once per device along a new leading axis, one slice on each device. The
    mesh axis is named like Brax's pmap axis ("i") so the state matches the sharding of its pmap
    outputs: another name compiled the training epoch a second time after the first epoch."""
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), ("i",)), jax.sharding.PartitionSpec("i"))
    return jax.tree.map(lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x)


# brax 0.14.2 (the newest release) replicates its training state with jax.device_put_replicated,
# which JAX 0.10 removed; this script only, so nothing else sees a patched jax.
if not hasattr(jax, "device_put_replicated"):
    jax.device_put_replicated = _device_put_replicated


# --- the Brax side ---------------------------------------------------------------------------


def unit_to_command(action: jax.Array, sim: SimConfig) -> jax.Array:
    """(..., 2) actions in [-1, 1] -> (..., 2) [v_mps in [0, max_v], w_radps in [-max_w, max_w]]."""
    lo = jnp.array([0.0, -sim.max_w_radps])
    hi = jnp.array([sim.max_v_mps, sim.max_w_radps])
    return lo + (jnp.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (hi - lo)


class UnitActions(brax_wrappers.Wrapper):
    """Brax's tanh policy acts in [-1, 1]^2; the env takes (v, w) commands."""

    def __init__(self, env, sim: SimConfig):
        super().__init__(env)
        self.sim = sim

    def step(self, state, action):
        return self.env.step(state, unit_to_command(action, self.sim))


class OurObservation(brax_wrappers.Wrapper):
    """Over a batch of B envs: the observation becomes ``policy.fuse_batch``'s network
    observation (B, 725 + clearance inputs), with the fusion history in ``info["fusion"]``; a
    state whose ``done`` is set holds a fresh episode's first observation (an auto-reset inside),
    so the history restarts there. With ``agent.shield`` the executed command is the shield's
    (``shield.filter_batch`` on the fused scan), as in our rollout; ``info["shielded"]`` (B,)
    marks the steps it replaced. The same stack our agent acts on, as an env-side wrapper."""

    def __init__(self, env, cfg: Config):
        super().__init__(env)
        self.cfg = cfg

    @property
    def observation_size(self) -> int:
        return obs_layout.OBS_SIZE + policy.clearance_dim(self.cfg)

    def _observe(self, state, fusion, reset):
        fusion, obs = policy.fuse_batch(fusion, state.obs, reset, self.cfg)
        return state.replace(obs=obs, info={**state.info, "fusion": fusion, "raw_obs": state.obs})

    def reset(self, rng):
        state = self.env.reset(rng)
        b = state.obs.shape[0]
        state.info["shielded"] = jnp.zeros((b,), bool)
        return self._observe(state, scan_fusion.init_state(self.cfg.agent.scan_fusion_scans, (b,)), jnp.ones((b,), bool))

    def step(self, state, action):
        info = dict(state.info)
        fusion, _ = info.pop("fusion"), info.pop("raw_obs")
        shielded = jnp.zeros(action.shape[:1], bool)
        if self.cfg.agent.shield:
            action, shielded = policy.shield_batch(state.obs, action, self.cfg)
        nxt = self.env.step(state.replace(obs=state.info["raw_obs"], info=info), action)
        nxt.info["shielded"] = shielded
        return self._observe(nxt, fusion, nxt.done > 0)


def wrap_for_brax(cfg: Config):
    """The ``wrap_env_fn`` for ``ppo.train``: Brax's ``envs.training.wrap`` with our fresh
    auto-reset in the place of its ``AutoResetWrapper``, and ``UnitActions`` outside."""

    def wrap(env, episode_length: int, action_repeat: int = 1, randomization_fn=None):
        if randomization_fn is not None:
            raise ValueError("no domain randomization here: NavEnv draws its layouts itself")
        env = brax_wrappers.EpisodeWrapper(brax_wrappers.VmapWrapper(env), episode_length, action_repeat)
        return UnitActions(OurObservation(BraxAutoReset(env), cfg), cfg.sim)

    return wrap


def brax_kwargs(cfg: Config, num_timesteps: int, n_intervals: int, seed: int, overrides: dict | None = None) -> dict:
    """``ppo.train`` keywords with our PPO shape and hyperparameters (``[ppo]`` of ``cfg``).
    ``num_evals`` counts the evaluation at step 0, so ``n_intervals`` + 1."""
    p = cfg.ppo
    kw = dict(
        num_timesteps=num_timesteps,
        num_evals=n_intervals + 1,
        run_evals=False,  # we score the snapshots on our trials; Brax's evaluator would cost a horizon per point
        num_eval_envs=1,  # its evaluator is still built (one reset); keep that small
        episode_length=cfg.env.horizon,
        num_envs=p.num_envs,
        unroll_length=p.rollout_steps,
        batch_size=p.num_envs // p.num_minibatches,  # sequences per minibatch, as ours
        num_minibatches=p.num_minibatches,
        num_updates_per_batch=p.epochs,
        learning_rate=p.lr,
        entropy_cost=p.ent_coef,
        discounting=p.gamma,
        gae_lambda=p.gae_lambda,
        clipping_epsilon=p.clip_eps,
        vf_loss_coefficient=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        normalize_observations=True,
        seed=seed,
        # the devices our trainer splits its env batch over (qsne_jax/devices.py: one per core),
        # so both sides use the same ones; Brax would take all, and assert they divide num_envs
        max_devices_per_host=env_split(cfg, jax.local_device_count()),
    )
    kw.update(overrides or {})
    return kw


def train_brax(cfg: Config, kwargs: dict, quiet: bool = False) -> tuple:
    """Run Brax's PPO. Returns (make_policy, points, train_metrics): ``points`` one dict per
    evaluation point (``env_steps``, ``wall_s``, ``params`` copied to host numpy), and
    ``train_metrics`` Brax's loss/sps metrics at each point after the first."""
    points, train_metrics, holder = [], [], {}
    t0 = time.perf_counter()

    def on_params(step, make_policy, params):
        holder["make_policy"] = make_policy
        wall_s = 0.0 if step == 0 else time.perf_counter() - t0  # step 0: the untrained policy
        points.append(dict(env_steps=int(step), wall_s=wall_s, params=jax.device_get(params)))

    def on_progress(step, metrics):
        row = dict(env_steps=int(step), **{k: float(v) for k, v in metrics.items()})
        train_metrics.append(row)
        if not quiet:
            print(f"brax ppo: step {step} {row.get('training/sps', float('nan')):,.0f} steps/s "
                  f"wall {time.perf_counter() - t0:.1f} s", flush=True)

    env = brax_envs.get_environment(f"qsne_{cfg.world.name}", cfg=cfg)
    brax_ppo.train(env, wrap_env_fn=wrap_for_brax(cfg), policy_params_fn=on_params, progress_fn=on_progress, **kwargs)
    return holder["make_policy"], points, train_metrics


def brax_controller(cfg: Config, make_policy) -> Controller:
    """Brax's deterministic policy as an evaluation controller, on the stack it trained on
    (``OurObservation``): the network observation of ``policy.fuse_batch`` and, with
    ``agent.shield``, the shield on the fused scan; aux ``shielded`` (N,)."""

    def act(params, fusion, state, first, key):
        fusion, obs = policy.fuse_batch(fusion, state.obs, first, cfg)
        action, _ = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))  # the key is unused
        cmd = unit_to_command(action, cfg.sim)
        shielded = jnp.zeros(cmd.shape[:1], bool)
        if cfg.agent.shield:
            cmd, shielded = policy.shield_batch(obs, cmd, cfg)
        return fusion, cmd, dict(shielded=shielded)

    return Controller(lambda n: scan_fusion.init_state(cfg.agent.scan_fusion_scans, (n,)), act)


def shield_rates(ep) -> np.ndarray:
    """(N,) the share of each trial's steps where the shield replaced the command."""
    return (ep.shielded & ep.active).sum(0) / np.maximum(ep.active.sum(0), 1)


def brax_trials(cfg: Config, make_policy, trials: int):
    """``f(params) -> (success (N,), collision (N,), shield rate (N,))`` of Brax's deterministic
    policy on the first ``trials`` evaluation trials, through ``evaluate`` (``brax_controller``),
    traced once for every params of the run."""
    env = brax_envs.get_environment(f"qsne_{cfg.world.name}", cfg=cfg)
    run = evaluator(env, brax_controller(cfg, make_policy), trials, TRIAL_KEY_BASE)

    def f(params):
        ep = run(params)
        return np.asarray(ep.success), np.asarray(ep.collision), shield_rates(ep)

    return f


# --- our side --------------------------------------------------------------------------------


def train_ours(cfg: Config, seed: int, run_dir: Path, quiet: bool = False) -> list[dict]:
    """``qsne train`` for one seed (checkpoint at every chunk end). Returns one dict per
    checkpoint: ``update``, ``env_steps``, ``wall_s`` (since just before ``train``)."""
    from qsne_jax.logs.mcap_read import McapLogReader
    from qsne_jax.train import checkpoint
    from qsne_jax.train.loop import train

    shutil.rmtree(run_dir, ignore_errors=True)  # a rerun starts over
    t0_ns = time.time_ns()
    train(cfg, [seed], run_dir, quiet=quiet)
    # the last update of a chunk is stamped when the chunk returned to the host
    stamp = McapLogReader(run_dir / "train.mcap").update_times_ns(seed)
    points = []
    for path in sorted((run_dir / "checkpoints").glob("ckpt_*.npz"), key=lambda p: int(p.stem.split("_")[1])):
        meta = checkpoint.read_meta(path)
        u = int(meta["update"])
        points.append(dict(update=u, env_steps=int(meta["env_steps"]), wall_s=(stamp[u] - t0_ns) / 1e9, path=str(path)))
    return points


def our_trials(cfg: Config, seed: int, points: list[dict], trials: int) -> list[tuple]:
    """(success (N,), collision (N,), shield rate (N,)) of our deterministic policy at the
    untrained params and at each checkpoint of ``points``, through one traced ``trial_runner``."""
    from qsne_jax.evaluate.trials import trial_runner
    from qsne_jax.train import checkpoint
    from qsne_jax.train.loop import Trainer

    trainer = Trainer(cfg, [seed])
    template = trainer.state_template()
    params = [trainer.init_params()] + [checkpoint.load(p["path"], template)[0].params for p in points]
    run = trial_runner(cfg, trainer.env, trainer.tables, trials, record=False)
    out = []
    for p in params:
        ep = run(jax.tree.map(lambda x: jnp.asarray(x)[0], p))  # the one seed
        out.append((np.asarray(ep.success), np.asarray(ep.collision), shield_rates(ep)))
    return out


# --- both ------------------------------------------------------------------------------------


def rates(success: np.ndarray, collision: np.ndarray, shield_rate: np.ndarray | None = None) -> dict:
    success, collision = np.asarray(success, bool), np.asarray(collision, bool)
    return dict(success_rate=float(success.mean()), collision_rate=float(collision.mean()),
                timeout_rate=float((~success & ~collision).mean()), trials=int(success.size),
                shield_rate=0.0 if shield_rate is None else float(np.mean(shield_rate)))


def budget(cfg: Config, steps: int, evals: int) -> dict:
    """Whole updates of ``cfg``'s PPO shape for ``steps``, rounded up to ``evals`` equal intervals."""
    spu = cfg.ppo.num_envs * cfg.ppo.rollout_steps
    n_updates = max(1, math.ceil(steps / spu))
    per = math.ceil(n_updates / max(1, min(evals, n_updates)))
    intervals = math.ceil(n_updates / per)
    return dict(env_steps_requested=steps, samples_per_update=spu, updates_per_interval=per, intervals=intervals,
                updates=per * intervals, env_steps=per * intervals * spu)


def success_at(curve: list[dict], t_s: float) -> float:
    """Success rate of the latest point of ``curve`` (sorted by ``wall_s``) with wall_s <= t_s."""
    return [p["success_rate"] for p in curve if p["wall_s"] <= t_s][-1]


def mean_curve(curves: list[list[dict]]) -> list[dict]:
    """Point-wise mean over seeds of curves evaluated at the same env steps."""
    keys = ("wall_s", "success_rate", "collision_rate", "timeout_rate")
    return [dict(env_steps=pts[0]["env_steps"], seeds=len(pts), **{k: float(np.mean([p[k] for p in pts])) for k in keys})
            for pts in zip(*curves)]


def common_end_s(runs: list[dict]) -> float:
    """The earliest last snapshot of either side over all seeds: where both still train."""
    return min(min(r["brax_ppo"]["curve"][-1]["wall_s"], r["qsne"]["curve"][-1]["wall_s"]) for r in runs)


def equal_wall_clock(runs: list[dict], every_s: float) -> list[dict]:
    """Both sides' success at t = 0, every_s, 2 every_s, ... up to the shorter run's end (each
    seed's own), per seed and as the mean over the seeds that reached t."""
    end = common_end_s(runs)
    rows = []
    for t in np.arange(0.0, end + 1e-9, every_s):
        b = [success_at(r["brax_ppo"]["curve"], t) for r in runs]
        q = [success_at(r["qsne"]["curve"], t) for r in runs]
        rows.append(dict(wall_s=float(t), brax_ppo=b, qsne=q, brax_ppo_mean=float(np.mean(b)), qsne_mean=float(np.mean(q))))
    return rows


def segments(runs: list[dict]) -> list[dict]:
    """The exact equal-wall-clock comparison: both sides' seed-mean success (each seed's latest
    snapshot trained by t) is a step function of t; one row per interval [t0_s, t1_s) on which
    neither changes, up to the shorter run's end (as ``equal_wall_clock``). No grid, so a
    window shorter than ``every_s`` where one side leads is not missed."""
    end = common_end_s(runs)
    ts = sorted({p["wall_s"] for r in runs for n in ("brax_ppo", "qsne") for p in r[n]["curve"] if p["wall_s"] < end})
    rows = []
    for t0, t1 in zip(ts, ts[1:] + [end]):
        b = float(np.mean([success_at(r["brax_ppo"]["curve"], t0) for r in runs]))
        q = float(np.mean([success_at(r["qsne"]["curve"], t0) for r in runs]))
        if rows and (rows[-1]["brax_ppo_mean"], rows[-1]["qsne_mean"]) == (b, q):
            rows[-1]["t1_s"] = t1
        else:
            rows.append(dict(t0_s=t0, t1_s=t1, brax_ppo_mean=b, qsne_mean=q))
    return rows


def report(result: dict) -> None:
    """Print the per-snapshot curves (each seed and the mean) and where Brax is not behind."""
    for name in ("brax_ppo", "qsne"):
        print(name)
        for i, m in enumerate(result["mean"][name]):
            per = " ".join(f"{100 * r[name]['curve'][i]['success_rate']:3.0f}/{r[name]['curve'][i]['wall_s']:5.1f}s"
                           for r in result["runs"])
            print(f"  {m['env_steps']:>9,} steps  mean success {100 * m['success_rate']:5.1f} % collided "
                  f"{100 * m['collision_rate']:5.1f} %  wall {m['wall_s']:6.1f} s  | per seed {per}")
    for row in segments(result["runs"]):
        flag = "  <- brax not behind" if row["brax_ppo_mean"] >= row["qsne_mean"] else ""
        print(f"  {row['t0_s']:6.1f}-{row['t1_s']:6.1f} s  brax {100 * row['brax_ppo_mean']:5.1f} %  "
              f"qsne {100 * row['qsne_mean']:5.1f} %{flag}")


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for name, label, colour in (("qsne", "qsne train (ours)", "C0"), ("brax_ppo", "Brax PPO (feed-forward)", "C1")):
        for ax, x in zip(axes, ("env_steps", "wall_s")):
            # in seconds a side's success is its latest snapshot's until the next one: steps
            draw = "steps-post" if x == "wall_s" else "default"
            for r in result["runs"]:  # each seed thin, the mean thick
                c = r[name]["curve"]
                ax.plot([p[x] for p in c], [100 * p["success_rate"] for p in c], "-", color=colour, alpha=0.3, lw=1,
                        drawstyle=draw)
            c = result["mean"][name]
            ax.plot([p[x] for p in c], [100 * p["success_rate"] for p in c], "o-", color=colour, label=label + ", mean",
                    drawstyle=draw)
    b = result["budget"]
    axes[0].set_xlabel("env steps")
    axes[1].set_xlabel("wall-clock seconds (build + cold compile + train)")
    axes[0].set_ylabel(f"success % ({b['trials']} fixed trials, deterministic)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend()
    seeds = ", ".join(str(r["seed"]) for r in result["runs"])
    fig.suptitle(f"{result['config']['world']['name']}: Brax PPO vs qsne train, {b['env_steps']:,} env steps, seeds {seeds} (thin: each seed)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_seed(cfg: Config, kwargs: dict, seed: int, trials: int, run_dir: Path, load: dict) -> dict:
    """Both trainers for one seed, then both scored on the trials at every snapshot."""
    kwargs = dict(kwargs, seed=seed)
    # each trainer builds its env from scratch: the geodesic goal fields (seconds per layout)
    # are memoised per process and would otherwise be free to whichever side comes second
    geodesic.clear_cache()
    t = time.perf_counter()
    make_policy, brax_points, brax_metrics = train_brax(cfg, kwargs)
    brax_train_s = time.perf_counter() - t
    load[f"seed{seed}_after_brax_train"] = os.getloadavg()
    our_dir = run_dir / f"qsne_seed{seed}"
    geodesic.clear_cache()
    t = time.perf_counter()
    our_points = train_ours(cfg, seed, our_dir)
    our_train_s = time.perf_counter() - t
    load[f"seed{seed}_after_qsne_train"] = os.getloadavg()

    t = time.perf_counter()
    run = brax_trials(cfg, make_policy, trials)
    brax_curve = [dict(env_steps=p["env_steps"], wall_s=p["wall_s"], **rates(*run(p["params"]))) for p in brax_points]
    ours = our_trials(cfg, seed, our_points, trials)  # the untrained params first
    our_curve = [dict(env_steps=p["env_steps"], wall_s=p["wall_s"], **rates(*r))
                 for p, r in zip([dict(env_steps=0, wall_s=0.0)] + our_points, ours)]
    for name, c in (("brax_ppo", brax_curve), ("qsne", our_curve)):
        print(f"seed {seed}", name, [(p["env_steps"], round(p["wall_s"], 1), p["success_rate"]) for p in c], flush=True)
    return dict(
        seed=seed,
        eval_wall_s=time.perf_counter() - t,
        brax_ppo=dict(ppo_train_kwargs=kwargs, train_wall_s=brax_train_s, curve=brax_curve, train_metrics=brax_metrics),
        qsne=dict(run_dir=str(our_dir), train_wall_s=our_train_s, curve=our_curve),
    )


def _parse_brax_set(items: list[str]) -> dict:
    out = {}
    for text in items:
        key, _, raw = text.partition("=")
        try:
            out[key.strip()] = ast.literal_eval(raw.strip())
        except (ValueError, SyntaxError):
            out[key.strip()] = raw.strip()
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "qsne.toml"))
    ap.add_argument("--set", action="append", default=[], help="config override, e.g. ppo.num_envs=64")
    ap.add_argument("--steps", type=int, default=1_000_000, help="env steps per learner")
    ap.add_argument("--evals", type=int, default=10, help="evaluation intervals (plus the untrained policy)")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seeds", default="0", help="e.g. 0-2 or 0,3")
    ap.add_argument("--every-s", type=float, default=15.0, help="time grid of the equal-wall-clock table")
    ap.add_argument("--brax-set", action="append", default=[], help="ppo.train keyword, e.g. unroll_length=20")
    ap.add_argument("--run-dir", default=str(ROOT / "runs" / "peer_brax_ppo"))
    ap.add_argument("--out", default=str(RESULTS / "peer_brax_ppo"), help="result path without suffix")
    ap.add_argument("--report", metavar="JSON", help="print the tables of a finished run's JSON, redraw its PNG, exit")
    args = ap.parse_args(argv)
    if args.report:
        result = json.loads(Path(args.report).read_text())
        report(result)
        plot(result, Path(args.report).with_suffix(".png"))
        return result
    import brax
    from qsne_jax.provenance import cpu_model, provenance

    seeds = parse_seeds(args.seeds)
    load = {"start": os.getloadavg()}
    base = load_config(args.config, args.set)
    b = budget(base, args.steps, args.evals)
    b.update(trials=args.trials, seeds=seeds)
    # ours: one chunk (and checkpoint) per evaluation interval, exactly b["updates"] updates
    cfg = replace(base, ppo={"total_steps": b["env_steps"]},
                  log={"updates_per_chunk": b["updates_per_interval"], "checkpoint_every_updates": b["updates_per_interval"]})
    kwargs = brax_kwargs(cfg, b["env_steps"], b["intervals"], seeds[0], _parse_brax_set(args.brax_set))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    result = dict(
        command=" ".join([Path(sys.argv[0]).name] + (sys.argv[1:] if argv is None else argv)),
        machine=dict(cpu=cpu_model(), cores=os.cpu_count(), devices=[str(d) for d in jax.devices()],
                     jax=jax.__version__, brax=brax.__version__, python=platform.python_version()),
        load_avg_1_5_15m=load,
        provenance=provenance(),
        config_file=str(args.config), overrides=args.set, config=to_dict(cfg),
        budget=b,
        wall_s_meaning="since just before the trainer was built: env construction + cold compilation (no persistent "
                       "cache) + training; 0 at the untrained point; evaluation not counted",
        brax_ppo_setup=dict(network="brax default make_ppo_networks (policy 4x32, value 5x256, tanh-Gaussian)",
                            action_map="[-1, 1]^2 -> [0, max_v] x [-max_w, max_w]",
                            observation="ours (OurObservation): fused scan, goal input, clearance input as configured",
                            shield=cfg.agent.shield),
        qsne_not_mapped_to_brax="agent.*, semantic.*, ppo.recon_coef, ppo.lr_decay",
        runs=[],
    )
    for seed in seeds:
        result["runs"].append(run_seed(cfg, kwargs, seed, args.trials, Path(args.run_dir), load))
        # after every seed, so an interrupted run keeps the seeds it finished
        result.update(mean={name: mean_curve([r[name]["curve"] for r in result["runs"]]) for name in ("brax_ppo", "qsne")},
                      equal_wall_clock=equal_wall_clock(result["runs"], args.every_s), segments=segments(result["runs"]))
        load["end"] = os.getloadavg()
        out.with_suffix(".json").write_text(json.dumps(result, indent=2))
        plot(result, out.with_suffix(".png"))
    report(result)
    print("wrote", out.with_suffix(".json"), out.with_suffix(".png"))
    return result


if __name__ == "__main__":
    main()
