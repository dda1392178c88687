"""The training-metrics contract: every number a training update logs, declared once.

The PPO update (``train/ppo.py``) and the training loop (``train/loop.py``, ``steps_per_s``;
the writer adds ``seed``) emit exactly ``NAMES`` per seed and update, on
``/train/seed<k>/metrics``; a TD3 iteration (``train/td3_loop.py``) emits ``TD3_NAMES``; ``qsne inspect`` ranks them by ``better``, ``qsne plot`` and the
study curves (``ablate/cells.py``, ``experiments/learn_office.py``) read them by name. A test
checks that a real update emits these keys and no others. No jax here: ``qsne inspect`` must
start fast.

Rates over "episodes that ended in this update's rollout" are NaN (logged as null) when none
ended, and TD3's learner numbers before it starts learning (``EXPECTED_NAN``); the MCAP writer
warns about any other non-finite number.
"""

from __future__ import annotations

from typing import NamedTuple


class Metric(NamedTuple):
    name: str
    unit: str
    better: int  # +1 higher is better, -1 lower is better, 0 neither (diagnostics, counters)
    doc: str


EPISODE_METRICS: tuple[Metric, ...] = (
    Metric("step", "env steps", 0, "env steps so far per seed, summed over its envs (the x axis)"),
    Metric("update", "updates", 0, "PPO updates (TD3: iterations of collecting and learning) done"),
    Metric("seed", "", 0, "the seed of this row (written by the logger)"),
    Metric("episodes", "episodes", 0, "training episodes that ended in this rollout"),
    Metric("episodic_return", "reward", +1, "mean undiscounted return of those episodes"),
    Metric("success_rate", "fraction", +1, "of those episodes, the share that reached the goal"),
    Metric("collision_rate", "fraction", -1, "of those episodes, the share that ended in a collision"),
    Metric("episode_length", "steps", 0, "mean length of those episodes (short is good only when they succeed)"),
    Metric("steps_to_goal", "steps", -1, "mean length of the successful ones"),
    Metric("curriculum_goal_max_m", "m", 0, "the start-goal distance cap this rollout trained under"),
    Metric("reward_mean", "reward", +1, "mean per-step reward of the rollout"),
    Metric("steps_per_s", "env steps / s", +1, "per seed, including the learner and host work of the chunk"),
)

TRAIN_METRICS: tuple[Metric, ...] = EPISODE_METRICS + (
    Metric("semantic_trigger_rate", "fraction", 0, "share of steps whose semantic gate fired"),
    Metric("semantic_query_rate", "fraction", 0, "share of steps that issued a (modelled) LLM query"),
    Metric("shield_rate", "fraction", 0, "share of steps whose command the safety shield replaced (0 without the shield)"),
    Metric("teacher_rate", "fraction", 0, "share of steps whose deterministic command the shield would replace (the teacher's targets; 0 without ppo.shield_teacher_coef)"),
    Metric("scan_null_rate", "fraction", 0, "share of null rays in the scans the policy read and the learner replays (after scan fusion)"),
    Metric("loss_total", "", -1, "the composite loss, mean over epochs and minibatches"),
    Metric("loss_policy", "", 0, "clipped surrogate (its sign carries no quality)"),
    Metric("loss_value", "reward^2", -1, "0.5 * squared value error"),
    Metric("loss_recon", "(m / r_max)^2", -1, "scan reconstruction mean squared error"),
    Metric("loss_teacher", "(box widths)^2", -1, "shield teacher: shielded share x squared command gap (0 unless ppo.shield_teacher_coef)"),
    Metric("entropy", "nats", 0, "policy entropy of the raw Gaussian"),
    Metric("approx_kl", "nats", 0, "E[(r - 1) - log r], old to new policy"),
    Metric("clip_frac", "fraction", 0, "share of samples whose ratio left [1 - eps, 1 + eps]"),
    Metric("ratio_mean", "", 0, "mean probability ratio"),
    Metric("first_minibatch_ratio_max_dev", "", 0, "max |ratio - 1| before the first gradient step (must be ~0)"),
    Metric("grad_norm", "", 0, "global gradient norm before clipping"),
)

TD3_METRICS: tuple[Metric, ...] = EPISODE_METRICS + (
    Metric("critic_loss", "reward^2", -1, "sum of the twin critics' squared TD errors, mean over the burst"),
    Metric("actor_loss", "reward", 0, "-Q1(s, mu(s)) over the burst's actor steps"),
    Metric("q1_mean", "reward", 0, "mean Q1 of the sampled transitions"),
    Metric("target_mean", "reward", 0, "mean clipped double-Q target y"),
    Metric("replay_transitions", "transitions", 0, "transitions the replay can sample"),
    Metric("risk_cp_mean", "fraction", 0, "mean largest collision probability per step (risk_td3; 0 otherwise)"),
    Metric("explore_random", "fraction", 0, "1 while the iteration acted uniformly at random (start_steps)"),
)

class EvalMetric(NamedTuple):
    name: str
    unit: str
    better: int  # +1 higher is better, -1 lower is better, 0 neither
    binary: bool  # a 0/1 outcome per trial (rates: Wilson intervals, McNemar's test)
    successes_only: bool  # defined only for trials that reached the goal
    doc: str


# The evaluation-metrics contract: every number a trial row carries (``evaluate/trials.py``
# ``trial_metrics``; the classical stack's rows add their own), read by the summaries and tests
# (``evaluate/stats.py``), the study tables and trials.csv (``ablate/``).
EVAL_METRICS: tuple[EvalMetric, ...] = (
    EvalMetric("success", "0/1", +1, True, False, "reached within env.goal_radius_m of the goal before a contact or the horizon"),
    EvalMetric("collisions", "0/1", -1, True, False, "ended at a contact (an episode ends at its first, so 0 or 1)"),
    EvalMetric("timeout", "0/1", -1, True, False, "neither: the horizon ran out"),
    EvalMetric("path_length_m", "m", -1, False, True, "distance driven to the goal"),
    EvalMetric("time_to_goal_s", "s", -1, False, True, "time to the goal"),
    EvalMetric("steps", "steps", 0, False, False, "control steps of the trial"),
    EvalMetric("trigger_rate", "fraction", 0, False, False, "share of steps whose semantic gate fired"),
    EvalMetric("shield_rate", "fraction", 0, False, False, "share of steps whose command the safety shield replaced"),
    EvalMetric("staleness_s", "s", 0, False, False, "mean age of the embedding in use (NaN: none was)"),
    EvalMetric("loc_error_mean_m", "m", -1, False, False, "position error of the pose estimate the goal input came from, mean over the steps (0 with the true pose)"),
    EvalMetric("loc_error_max_m", "m", -1, False, False, "its largest"),
    EvalMetric("loc_error_final_m", "m", -1, False, False, "at the trial's last step"),
)
EVAL_NAMES = tuple(m.name for m in EVAL_METRICS)

BY_NAME = {m.name: m for m in TRAIN_METRICS + TD3_METRICS}
# NaN (written as null) by design, not a fault: the per-episode numbers of an update where no
# episode ended, and TD3's learner numbers before td3.update_after (actor_loss also on the
# critic-only rounds of a burst)
EXPECTED_NAN = frozenset({"episodic_return", "success_rate", "collision_rate", "episode_length", "steps_to_goal",
                          "critic_loss", "actor_loss", "q1_mean", "target_mean"})
NAMES = tuple(m.name for m in TRAIN_METRICS)
TD3_NAMES = tuple(m.name for m in TD3_METRICS)


def better(name: str) -> int:
    """+1 / -1 / 0 for a declared metric; 0 for any other key."""
    m = BY_NAME.get(name)
    return m.better if m else 0
