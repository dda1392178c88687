"""The paper's prompt (section 2.5), sector names, and the query handed to a backend.

Sector k (k = 0..11) is centred on 30k degrees counter-clockwise from the robot's forward
axis (rays 60k-30 .. 60k+29 of the 720, ray 0 forward, ray 180 left). Its name is fixed here
once so that the prompt, the rules describer and the response parser agree.

The template is the paper's, as the authors' code words it, with two changes that the notes
on the authors' code call for: the odometry is the body-frame goal (dx, dy, bearing) rather
than an absolute pose, and an all-null sector prints ``null`` for its mean and variance
instead of 0 (a 0 m mean reads as "obstacle touching the robot"). One clause says which way
the sectors run; without it no reader can tell "right-front" from "left-front".
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np

NUM_SECTORS = 12
SECTOR_WIDTH_DEG = 30.0

# Sector k is centred on 30k deg CCW from forward. "right-front" (300 deg) is the paper's
# example; each name says the dominant direction first.
SECTOR_NAMES: tuple[str, ...] = (
    "front",  # 0
    "front-left",  # 30
    "left-front",  # 60
    "left",  # 90
    "left-rear",  # 120
    "rear-left",  # 150
    "rear",  # 180
    "rear-right",  # 210
    "right-rear",  # 240
    "right",  # 270
    "right-front",  # 300
    "front-right",  # 330
)

PROMPT_TEMPLATE = (
    "Analyze laser scan summary (12 sectors of 30 deg, counterclockwise from front: "
    "{sector_names}; mean ranges (m): [{means}], variances (m^2): [{variances}], "
    "null percentages: [{nulls}]) and odometry (goal in robot frame: ({dx:.2f}, {dy:.2f}) m, "
    "bearing: {bearing:.2f} rad, velocities: ({v:.2f} m/s, {w:.2f} rad/s)). "
    "Describe potential obstacles and suggest navigation actions in one short sentence."
)


def prompt_hash(template: str = PROMPT_TEMPLATE) -> str:
    """sha256 hex digest of the template text: the manifest's record of which prompt was used."""
    return hashlib.sha256(template.encode("utf-8")).hexdigest()


class Situation(NamedTuple):
    """One situation as the describers see it (host-side numpy, float).

    mean_m: (12,) mean range of the non-null rays per sector (undefined where all null).
    var_m2: (12,) population variance of the non-null rays per sector.
    null_frac: (12,) fraction of null rays per sector in [0, 1].
    odom: (5,) [dx_body_m, dy_body_m, dphi_rad (bearing to goal, CCW +), v_mps, w_radps].
    """

    mean_m: np.ndarray
    var_m2: np.ndarray
    null_frac: np.ndarray
    odom: np.ndarray


class Query(NamedTuple):
    """What a backend receives: the prompt text and the numbers it was made from."""

    prompt: str
    situation: Situation


def sector_known(null_frac: np.ndarray) -> np.ndarray:
    """(12,) bool: the sector has at least one non-null ray (an all-null sector is unknown,
    never "near")."""
    return np.asarray(null_frac) < 1.0 - 1e-6


def _fmt_list(values: np.ndarray, known: np.ndarray, fmt: str) -> str:
    return ", ".join(format(float(v), fmt) if k else "null" for v, k in zip(values, known))


def format_prompt(situation: Situation, template: str = PROMPT_TEMPLATE) -> str:
    """The prompt for one situation (numbers rounded to 2 decimals, null % to integers)."""
    mean_m, var_m2, null_frac, odom = (np.asarray(a, np.float64) for a in situation)
    known = sector_known(null_frac)
    return template.format(
        sector_names=", ".join(SECTOR_NAMES),
        means=_fmt_list(mean_m, known, ".2f"),
        variances=_fmt_list(var_m2, known, ".2f"),
        nulls=", ".join(f"{100.0 * p:.0f}" for p in null_frac),
        dx=odom[0],
        dy=odom[1],
        bearing=odom[2],
        v=odom[3],
        w=odom[4],
    )


def make_query(situation: Situation, template: str = PROMPT_TEMPLATE) -> Query:
    return Query(format_prompt(situation, template), situation)


def sector_of_bearing(bearing_rad: float) -> int:
    """Index of the sector that contains a body-frame bearing (CCW from forward)."""
    deg = np.degrees(bearing_rad) % 360.0
    return int(np.floor((deg + SECTOR_WIDTH_DEG / 2) / SECTOR_WIDTH_DEG)) % NUM_SECTORS
