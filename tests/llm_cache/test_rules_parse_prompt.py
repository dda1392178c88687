"""The rules describer on hand-made summaries, the regex parser, and the prompt."""

import numpy as np
import pytest

from qsne_jax.llm_cache.parse import ACTIONS, DISTANCE_BANDS, distance_band, parse_response
from qsne_jax.llm_cache.prompt import (
    PROMPT_TEMPLATE,
    SECTOR_NAMES,
    Situation,
    format_prompt,
    prompt_hash,
    sector_of_bearing,
)
from qsne_jax.llm_cache.rules import describe_fields

GOAL_AHEAD = np.array([6.0, 0.0, 0.0, 1.0, 0.0])  # dx, dy, bearing, v, w


def _sit(mean=None, var=0.3, null=0.5, odom=GOAL_AHEAD):
    mean = np.full(12, 12.0) if mean is None else np.asarray(mean, float)
    return Situation(mean, np.full(12, var) if np.isscalar(var) else np.asarray(var), np.full(12, null) if np.isscalar(null) else np.asarray(null), np.asarray(odom, float))


def test_near_obstacle_ahead():
    mean = np.full(12, 12.0)
    mean[0] = 0.6
    mean[3] = 9.0  # left is freer than right (12 vs ... right set lower below)
    mean[9:12] = [4.0, 4.0, 4.0]
    text, f = describe_fields(_sit(mean))
    assert f["sector"] == "front" and f["distance"] == "<1 m"
    assert f["action"] == "sharp left turn"  # left side has more room
    assert text.startswith("Obstacle") and "front at <1 m" in text and "recommend sharp left turn" in text


def test_obstacle_right_front_gives_the_papers_sentence():
    mean = np.full(12, 12.0)
    mean[10] = 2.5  # right-front, 300 deg
    odom = np.array([5.0, 0.0, 0.0, 1.0, 0.0])
    text, f = describe_fields(_sit(mean, odom=odom))
    assert f == {"sector": "right-front", "distance": "2-3 m", "action": "go straight"}
    mean[11] = 2.8  # front-right (330 deg) too: a cluster reaching into the front arc -> veer left
    text, f = describe_fields(_sit(mean, odom=odom))
    assert text.startswith("Obstacle cluster on right-front at 2-3 m;")
    assert text.endswith("recommend slight left turn.")
    assert f["action"] == "slight left turn"


def test_all_clear_steers_to_goal():
    odom = np.array([0.0, 8.0, np.pi / 2, 1.0, 0.0])  # goal to the left
    text, f = describe_fields(_sit(odom=odom))
    assert f["sector"] == "none" and f["distance"] == "none"
    assert text.startswith("No obstacles within 5 m")
    assert "goal left at 8 m" in text
    assert f["action"] == "sharp left turn"
    _, f = describe_fields(_sit())
    assert f["action"] == "go straight"


def test_blacked_out_sector_is_unknown_not_near():
    null = np.full(12, 0.5)
    null[0] = 1.0  # front sector has no returns at all
    mean = np.full(12, 12.0)
    mean[0] = 30.0  # what sector_summary reports for an all-null sector (r_max)
    text, f = describe_fields(_sit(mean, null=null))
    assert "front blacked out (no returns)" in text
    assert f["sector"] == "none"  # no *known* obstacle
    assert f["action"] == "slow down"  # blind straight ahead
    # Even a 0 m "mean" of an all-null sector is not an obstacle.
    mean[0] = 0.0
    _, f2 = describe_fields(_sit(mean, null=null))
    assert f2["sector"] == "none" and f2["distance"] == "none"


def test_everything_blacked_out():
    text, f = describe_fields(_sit(null=1.0))
    assert text.startswith("All sectors blacked out")
    assert f["sector"] == "unknown" and f["action"] == "slow down"


def test_rules_fields_are_what_the_parser_reads():
    rng = np.random.default_rng(0)
    for _ in range(300):
        null = np.where(rng.uniform(size=12) < 0.1, 1.0, rng.uniform(0, 0.9, 12))
        b = rng.uniform(-np.pi, np.pi)
        odom = np.array([5 * np.cos(b), 5 * np.sin(b), b, 1.0, 0.0])
        s = _sit(rng.uniform(0.2, 15.0, 12), rng.uniform(0, 5, 12), null, odom)
        text, f = describe_fields(s)
        assert parse_response(text) == f, text
        assert f["action"] in ACTIONS
        assert f["distance"] in DISTANCE_BANDS + ("none", "unknown")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("Obstacle cluster on right-front at 2–3 m; recommend slight left turn.", ("right-front", "2-3 m", "slight left turn")),
        ("There is an obstacle about 1.5 meters ahead on the left; I suggest turning right slightly.", ("front-left", "1-2 m", "slight right turn")),
        ("Wall in the front right at 2 to 3 m, proceed with caution.", ("front-right", "2-3 m", "slow down")),
        ("Path is clear, continue straight toward the goal.", ("none", "none", "go straight")),
        ("Obstacles behind the robot within 1 m; stop and turn left.", ("rear", "<1 m", "stop")),
        ("I cannot tell.", ("unknown", "unknown", "unknown")),
    ],
)
def test_parser_on_free_text(text, expected):
    f = parse_response(text)
    assert (f["sector"], f["distance"], f["action"]) == expected


def test_distance_bands():
    assert [distance_band(r) for r in (0.2, 1.0, 2.9, 4.0, 7.0, 25.0)] == list(DISTANCE_BANDS)


def test_sector_geometry():
    assert len(set(SECTOR_NAMES)) == 12
    assert SECTOR_NAMES[sector_of_bearing(0.0)] == "front"
    assert SECTOR_NAMES[sector_of_bearing(np.pi / 2)] == "left"
    assert SECTOR_NAMES[sector_of_bearing(-np.pi / 2)] == "right"
    assert SECTOR_NAMES[sector_of_bearing(np.pi)] == "rear"
    assert SECTOR_NAMES[sector_of_bearing(np.radians(-60))] == "right-front"
    assert sector_of_bearing(np.radians(14.9)) == 0 and sector_of_bearing(np.radians(15.1)) == 1


def test_prompt_has_the_papers_parts_and_nulls():
    null = np.full(12, 0.5)
    null[4] = 1.0
    p = format_prompt(_sit(null=null, odom=[1.0, -2.0, -1.1, 0.5, 0.1]))
    assert p.startswith("Analyze laser scan summary (12 sectors")
    assert "Describe potential obstacles and suggest navigation actions" in p
    assert "mean ranges (m): [12.00, 12.00, 12.00, 12.00, null," in p  # sector 4 unknown, not 0
    assert "null percentages: [50, 50, 50, 50, 100," in p
    assert "goal in robot frame: (1.00, -2.00) m, bearing: -1.10 rad" in p
    assert len(prompt_hash()) == 64 and prompt_hash() == prompt_hash(PROMPT_TEMPLATE)
    assert prompt_hash("other") != prompt_hash()
