"""The ``rules`` describer: a deterministic stand-in for the LLM, not a language model.

It reads the same numbers the prompt carries (sector means, variances, null fractions, the
body-frame goal and velocities) and writes the kind of sentence the paper shows, e.g.
"Obstacle cluster on right-front at 2-3 m; goal front-left at 6 m; recommend slight left
turn." It exists so that a cache can be built offline and reproducibly; its texts are simpler
and more regular than an LLM's, and anything measured with a rules cache measures this
describer, not GPT-4o or Llama.

An all-null sector is *unknown* (said as "blacked out"), never a near obstacle.
"""

from __future__ import annotations

import numpy as np

from qsne_jax.llm_cache.parse import NONE, UNKNOWN, distance_band
from qsne_jax.llm_cache.prompt import (
    NUM_SECTORS,
    SECTOR_NAMES,
    Situation,
    sector_known,
    sector_of_bearing,
)

# A sector whose mean range is below this counts as holding an obstacle worth naming.
OBSTACLE_M = 5.0
# In the front arc: below STOP_M the robot must turn hard; below AVOID_M it should veer.
STOP_M = 1.0
AVOID_M = 3.0
# Neighbours of the nearest sector join its "cluster" when this close to it in range.
CLUSTER_SLACK_M = 1.0
# Population variance above the paper's trigger threshold tau in more than half the known
# sectors: the scan is called noisy.
NOISY_VAR_M2 = 2.0
# Goal-bearing thresholds for steering when the way ahead is clear.
STRAIGHT_RAD = np.radians(15.0)
SLIGHT_RAD = np.radians(60.0)

FRONT_ARC = (11, 0, 1)  # -30, 0, +30 deg
LEFT_SIDE = (1, 2, 3)  # 30..90 deg
RIGHT_SIDE = (9, 10, 11)  # 270..330 deg

RULES_VERSION = "rules-v1"


def _side_clearance_m(mean_m: np.ndarray, known: np.ndarray, sectors: tuple[int, ...]) -> float:
    """Nearest known range on a side; an all-unknown side counts as OBSTACLE_M (neither
    preferred nor avoided outright)."""
    vals = [mean_m[s] for s in sectors if known[s]]
    return float(np.min(vals)) if vals else OBSTACLE_M


def _turn_away(mean_m, known, goal_bearing_rad: float, nearest_front: int | None) -> str:
    """'left' or 'right' to avoid a front obstacle: the side with more room; when both have
    about the same, away from the nearest front sector; then toward the goal."""
    left = _side_clearance_m(mean_m, known, LEFT_SIDE)
    right = _side_clearance_m(mean_m, known, RIGHT_SIDE)
    if abs(left - right) > 0.25:
        return "left" if left > right else "right"
    if nearest_front == 1:
        return "right"
    if nearest_front == 11:
        return "left"
    return "left" if goal_bearing_rad >= 0 else "right"


def _names(idx: list[int]) -> str:
    names = [SECTOR_NAMES[i] for i in idx]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def describe_fields(situation: Situation) -> tuple[str, dict[str, str]]:
    """One situation -> (sentence, fields {"sector", "distance", "action"}).

    The fields are what ``parse.parse_response`` reads back from the sentence (tested)."""
    mean_m, var_m2, null_frac, odom = (np.asarray(a, np.float64) for a in situation)
    known = sector_known(null_frac)
    dx_m, dy_m, bearing_rad = float(odom[0]), float(odom[1]), float(odom[2])
    goal_m = float(np.hypot(dx_m, dy_m))

    clauses: list[str] = []
    # Nothing known at all: the fields say "unknown", as the parser reads such a sentence.
    fields = {"sector": UNKNOWN, "distance": UNKNOWN, "action": "go straight"}

    # Obstacle: the nearest known sector, with its near neighbours as a cluster.
    masked = np.where(known, mean_m, np.inf)
    nearest = int(np.argmin(masked))
    if np.isfinite(masked[nearest]) and masked[nearest] < OBSTACLE_M:
        d = masked[nearest]
        members = 1 + sum(
            masked[(nearest + o) % NUM_SECTORS] < min(d + CLUSTER_SLACK_M, OBSTACLE_M)
            for o in (-1, 1)
        )
        kind = "Obstacle cluster" if members > 1 else "Obstacle"
        band = distance_band(d)
        clauses.append(f"{kind} on {SECTOR_NAMES[nearest]} at {band}")
        fields["sector"], fields["distance"] = SECTOR_NAMES[nearest], band
    elif known.any():
        clauses.append(
            f"No obstacles within {OBSTACLE_M:.0f} m" + ("" if known.all() else " in visible sectors")
        )
        fields["sector"], fields["distance"] = NONE, NONE

    unknown = [i for i in range(NUM_SECTORS) if not known[i]]
    if len(unknown) == NUM_SECTORS:
        clauses.append("all sectors blacked out (no returns)")
    elif len(unknown) > 4:
        clauses.append(f"{len(unknown)} sectors blacked out (no returns)")
    elif unknown:
        clauses.append(f"{_names(unknown)} blacked out (no returns)")

    known_vars = var_m2[known]
    if known_vars.size and np.mean(known_vars > NOISY_VAR_M2) > 0.5:
        clauses.append("readings noisy")

    clauses.append(f"goal {SECTOR_NAMES[sector_of_bearing(bearing_rad)]} at {goal_m:.0f} m")

    # Action: the front arc first, then the goal.
    front = [s for s in FRONT_ARC if known[s]]
    front_min = min((mean_m[s] for s in front), default=np.inf)
    nearest_front = min(front, key=lambda s: mean_m[s]) if front else None
    if front_min < STOP_M:
        action = f"sharp {_turn_away(mean_m, known, bearing_rad, nearest_front)} turn"
    elif front_min < AVOID_M:
        action = f"slight {_turn_away(mean_m, known, bearing_rad, nearest_front)} turn"
    elif not known[0]:  # blind straight ahead: nothing says the way is free
        action = "slow down"
    elif abs(bearing_rad) < STRAIGHT_RAD:
        action = "go straight"
    else:
        side = "left" if bearing_rad > 0 else "right"
        # The sectors the turn sweeps into (30 deg off the nose up to the goal, at most 90):
        # if one is blocked, pass the obstacle first rather than turn into it.
        last = sector_of_bearing(float(np.clip(bearing_rad, -np.pi / 2, np.pi / 2)))
        span = range(1, last + 1) if side == "left" else range(last, NUM_SECTORS)
        if any(known[j] and mean_m[j] < AVOID_M for j in span):
            action = "go straight"
        else:
            action = f"slight {side} turn" if abs(bearing_rad) < SLIGHT_RAD else f"sharp {side} turn"
    fields["action"] = action

    text = "; ".join(clauses) + f"; recommend {action}."
    return text[0].upper() + text[1:], fields


def describe(situation: Situation) -> str:
    """The sentence alone (see ``describe_fields``)."""
    return describe_fields(situation)[0]
