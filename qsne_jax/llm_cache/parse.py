"""Regex parsing of a describer's answer into structured fields (paper 2.5: "the response is
regex-parsed"), kept beside the text in the cache.

Fields (all strings, ``"unknown"`` when the text does not say):
  sector:   one of ``prompt.SECTOR_NAMES``, or ``"none"`` when the text says there is no
            obstacle.
  distance: one of ``DISTANCE_BANDS`` (a stated range or number is mapped to the band holding
            its midpoint), or ``"none"``.
  action:   one of ``ACTIONS``.
The same parser reads the rules describer's sentences and an LLM's free text.
"""

from __future__ import annotations

import re

from qsne_jax.llm_cache.prompt import SECTOR_NAMES

UNKNOWN = "unknown"
NONE = "none"

# (upper edge in m, label); the last band is open.
DISTANCE_EDGES_M: tuple[tuple[float, str], ...] = (
    (1.0, "<1 m"),
    (2.0, "1-2 m"),
    (3.0, "2-3 m"),
    (5.0, "3-5 m"),
    (10.0, "5-10 m"),
    (float("inf"), ">10 m"),
)
DISTANCE_BANDS: tuple[str, ...] = tuple(label for _, label in DISTANCE_EDGES_M)

ACTIONS: tuple[str, ...] = (
    "stop",
    "slow down",
    "go straight",
    "slight left turn",
    "left turn",
    "sharp left turn",
    "slight right turn",
    "right turn",
    "sharp right turn",
)

FIELD_NAMES: tuple[str, ...] = ("sector", "distance", "action")


def distance_band(range_m: float) -> str:
    """The band label that holds ``range_m``."""
    for edge, label in DISTANCE_EDGES_M:
        if range_m < edge:
            return label
    return DISTANCE_EDGES_M[-1][1]


# --- sectors: "front right", "right-front", "front_right", "ahead", "behind" ------------------
_SIDE = r"(front|forward|ahead|left|right|rear|back|behind)"
_SECTOR_RE = re.compile(rf"\b{_SIDE}(?:[\s_-]+{_SIDE})?\b", re.IGNORECASE)
_CANON = {"forward": "front", "ahead": "front", "back": "rear", "behind": "rear"}

# --- distances ------------------------------------------------------------------------------
_NUM = r"(\d+(?:\.\d+)?)"
_UNIT = r"\s*(?:m\b|meters?\b|metres?\b)"
_RANGE_RE = re.compile(rf"{_NUM}\s*(?:-|–|—|to)\s*{_NUM}{_UNIT}", re.IGNORECASE)
_BELOW_RE = re.compile(rf"(?:<|under|below|less than|within)\s*{_NUM}{_UNIT}", re.IGNORECASE)
_ABOVE_RE = re.compile(rf"(?:>|over|beyond|more than)\s*{_NUM}{_UNIT}", re.IGNORECASE)
_SINGLE_RE = re.compile(rf"{_NUM}{_UNIT}", re.IGNORECASE)

# --- actions, most specific first; the earliest match in the text wins ---------------------
_T = r"turn(?:ing|s)?"
_TO = r"(?:to\s+(?:the|your)\s+)?"


def _slight(side: str) -> str:
    return (
        rf"\b(?:slight(?:ly)?|gentle|gently|small|minor)\s+(?:{_T}\s+|veer\s+|steer\s+)?{_TO}{side}"
        rf"|\b(?:veer|bear|steer|nudge)\w*\s+(?:slightly\s+)?{_TO}{side}"
        rf"|\b{_T}\s+(?:slightly|gently|a\s+little)\s+{_TO}{side}"
        rf"|\b{_T}\s+{_TO}{side}\s+(?:slightly|gently|a\s+little)"
    )


def _sharp(side: str) -> str:
    return (
        rf"\b(?:sharp|hard|strong)(?:ly)?\s+(?:{_T}\s+)?{_TO}{side}"
        rf"|\b{_T}\s+(?:sharply|hard)\s+{_TO}{side}|\b{_T}\s+{_TO}{side}\s+(?:sharply|hard)"
    )


# Most specific first; the earliest match in the text wins, ties go to the earlier pattern.
_ACTION_PATTERNS: tuple[tuple[str, re.Pattern[str]], ...] = tuple(
    (name, re.compile(p, re.IGNORECASE))
    for name, p in (
        ("sharp left turn", _sharp("left")),
        ("sharp right turn", _sharp("right")),
        ("slight left turn", _slight("left")),
        ("slight right turn", _slight("right")),
        ("left turn", rf"\b{_T}\s+{_TO}left|\bleft\s+turn"),
        ("right turn", rf"\b{_T}\s+{_TO}right|\bright\s+turn"),
        ("stop", r"\b(?:stop|halt)"),
        ("slow down", r"\bproceed\s+(?:slowly|carefully|with\s+caution)|\bslow(?:ing|ly)?\b|\breduce\s+speed|\bcaution"),
        ("go straight", r"\b(?:straight|continue|proceed|forward|maintain\s+(?:course|heading))"),
    )
)
# Side words inside an action ("turn left") say where to go, not where the obstacle is.
_ACTION_SIDE = re.compile(
    r"\b(?:turn|veer|steer|bear|move|head|go|swerve)\w*\s+(?:\w+\s+){0,2}?(?:left|right)\b", re.IGNORECASE
)

_OBSTACLE_WORDS = re.compile(
    r"\b(?:obstacles?|obstruction|wall|object|cluster|blocked|clutter|barrier)\b", re.IGNORECASE
)
_NO_OBSTACLE = re.compile(
    r"\b(?:no\s+(?:\w+\s+)?obstacles?|all\s+clear|path\s+(?:is\s+)?clear|clear\s+path)\b",
    re.IGNORECASE,
)
# A '.' splits only where it ends a sentence, not inside "1.5 m".
_CLAUSE_SPLIT = re.compile(r"[;\n]|\.(?!\d)|,\s+(?=(?:and\s+)?(?:recommend|suggest|so|then))", re.IGNORECASE)
_ADVICE = re.compile(r"\b(?:recommend|suggest|advise|should|consider|action)", re.IGNORECASE)


def _sector_in(text: str) -> str | None:
    """A sector name in free text: "right-front", "front right", "ahead on the left"
    (front-left); side words inside an action phrase are ignored."""
    text = _ACTION_SIDE.sub(" ", text)
    words: list[str] = []
    for m in _SECTOR_RE.finditer(text):
        a = _CANON.get(m.group(1).lower(), m.group(1).lower())
        b = _CANON.get(m.group(2).lower(), m.group(2).lower()) if m.group(2) else None
        if b is not None and b != a and f"{a}-{b}" in SECTOR_NAMES:
            return f"{a}-{b}" if not words else words[0]
        words.append(a)
        if b is not None:
            words.append(b)
    distinct = list(dict.fromkeys(words))
    if len(distinct) >= 2 and f"{distinct[0]}-{distinct[1]}" in SECTOR_NAMES:
        return f"{distinct[0]}-{distinct[1]}"
    return distinct[0] if distinct and distinct[0] in SECTOR_NAMES else None


def _distance_in(text: str) -> str | None:
    m = _RANGE_RE.search(text)
    if m:
        return distance_band(0.5 * (float(m.group(1)) + float(m.group(2))))
    m = _BELOW_RE.search(text)
    if m:
        return distance_band(0.5 * float(m.group(1)))
    m = _ABOVE_RE.search(text)
    if m:
        return distance_band(float(m.group(1)) + 1e-6)
    m = _SINGLE_RE.search(text)
    if m:
        return distance_band(float(m.group(1)))
    return None


def _action_in(text: str) -> str | None:
    best = None
    for name, pat in _ACTION_PATTERNS:
        m = pat.search(text)
        if m and (best is None or m.start() < best[0]):
            best = (m.start(), name)
    return best[1] if best else None


def parse_response(text: str) -> dict[str, str]:
    """Fields of one answer: {"sector", "distance", "action"} -> str (see module docstring).

    The obstacle's sector and distance come from the first clause that names an obstacle (so
    a goal distance later in the sentence is not read as the obstacle's); the action from the
    first clause that gives advice, else from the whole text."""
    clauses = [c.strip() for c in _CLAUSE_SPLIT.split(text) if c and c.strip()]
    fields = {"sector": UNKNOWN, "distance": UNKNOWN, "action": UNKNOWN}

    obstacle_clause = None
    for c in clauses:
        if _NO_OBSTACLE.search(c):
            if obstacle_clause is None:
                fields["sector"], fields["distance"] = NONE, NONE
            continue
        if _OBSTACLE_WORDS.search(c):
            obstacle_clause = c
            break
    if obstacle_clause is not None:
        fields["sector"] = _sector_in(obstacle_clause) or UNKNOWN
        fields["distance"] = _distance_in(obstacle_clause) or UNKNOWN

    advice = [c for c in clauses if _ADVICE.search(c)]
    action = None
    for c in advice:
        action = _action_in(c)
        if action:
            break
    fields["action"] = action or _action_in(text) or UNKNOWN
    return fields
