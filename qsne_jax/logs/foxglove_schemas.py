"""Foxglove's well-known message schemas as JSON Schema, plus the few schemas of our own.

Foxglove picks a renderer by the MCAP *schema name* (``foxglove.LaserScan`` etc.) and decodes
``json``-encoded messages with ``JSON.parse``; the schema text only tells its panels the field
types. So we write the schemas ourselves (no protobuf dependency) with the field names, types and
``required`` lists of Foxglove's published JSON schemas (foxglove-sdk ``schemas/jsonschema``),
leaving out the newer optional provenance fields (``message_id``, ``lineage``).

Foxglove's JSON-schema parser (``parseJsonSchema`` in its mcap-support package) accepts, per field,
``boolean``/``string``/``number``/``integer``/``object``/``array`` or a ``oneOf`` of numeric
``const`` (enums) and throws on anything else, so the schemas keep to exactly that.

Everything here is plain dicts; ``schema_bytes(name)`` gives what goes into the MCAP Schema record.
"""

from __future__ import annotations

import json
from typing import Any

JSON_SCHEMA_ENCODING = "jsonschema"  # MCAP well-known schema encoding for JSON Schema
JSON_MESSAGE_ENCODING = "json"  # MCAP well-known message encoding


def _obj(title: str | None, props: dict[str, Any], required: bool = True, **extra) -> dict:
    out: dict[str, Any] = {"type": "object", "properties": props}
    if title:
        out["title"] = title
    if required:
        out["required"] = list(props)
    out.update(extra)
    return out


def _num(desc: str = "") -> dict:
    return {"type": "number", "description": desc} if desc else {"type": "number"}


def _enum(*names: str) -> dict:
    """An integer enum the way Foxglove writes it (and its JSON-schema parser expects): a
    ``oneOf`` of titled numeric constants, no ``type``."""
    return {"oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


def _arr(items: dict, desc: str = "") -> dict:
    out = {"type": "array", "items": items}
    if desc:
        out["description"] = desc
    return out


TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
DURATION = {
    "type": "object",
    "title": "duration",
    "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
VECTOR3 = _obj("foxglove.Vector3", {"x": _num(), "y": _num(), "z": _num()})
QUATERNION = _obj("foxglove.Quaternion", {"x": _num(), "y": _num(), "z": _num(), "w": _num()})
POSE = _obj("foxglove.Pose", {"position": VECTOR3, "orientation": QUATERNION})
COLOR = _obj("foxglove.Color", {"r": _num(), "g": _num(), "b": _num(), "a": _num()})
KEY_VALUE = _obj("foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}})

LASER_SCAN = _obj(
    "foxglove.LaserScan",
    {
        "timestamp": TIME,
        "frame_id": {"type": "string"},
        "pose": POSE,
        "start_angle": _num("Bearing of first point, in radians"),
        "end_angle": _num("Bearing of last point, in radians"),
        "ranges": _arr(_num(), "Distance of detections from origin (m), equally spaced bearings"),
        "intensities": _arr(_num(), "qsne: 1 = ray returned, 0 = null ray (range written as 0)"),
    },
)
POSE_IN_FRAME = _obj(
    "foxglove.PoseInFrame", {"timestamp": TIME, "frame_id": {"type": "string"}, "pose": POSE}
)
FRAME_TRANSFORM = _obj(
    "foxglove.FrameTransform",
    {
        "timestamp": TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": VECTOR3,
        "rotation": QUATERNION,
    },
)

_CUBE = _obj("foxglove.CubePrimitive", {"pose": POSE, "size": VECTOR3, "color": COLOR})
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": POSE, "size": VECTOR3, "color": COLOR})
_CYLINDER = _obj(
    "foxglove.CylinderPrimitive",
    {"pose": POSE, "size": VECTOR3, "bottom_scale": _num(), "top_scale": _num(), "color": COLOR},
)
_ARROW = _obj(
    "foxglove.ArrowPrimitive",
    {
        "pose": POSE,
        "shaft_length": _num(),
        "shaft_diameter": _num(),
        "head_length": _num(),
        "head_diameter": _num(),
        "color": COLOR,
    },
)
_LINE = _obj(
    "foxglove.LinePrimitive",
    {
        "type": _enum("LINE_STRIP", "LINE_LOOP", "LINE_LIST"),
        "pose": POSE,
        "thickness": _num(),
        "scale_invariant": {"type": "boolean"},
        "points": _arr(_obj("foxglove.Point3", {"x": _num(), "y": _num(), "z": _num()})),
        "color": COLOR,
        "colors": _arr(COLOR),
        "indices": _arr({"type": "integer", "minimum": 0}),
    },
)
_TRIANGLES = _obj(
    "foxglove.TriangleListPrimitive",
    {
        "pose": POSE,
        "points": _arr(_obj("foxglove.Point3", {"x": _num(), "y": _num(), "z": _num()})),
        "color": COLOR,
        "colors": _arr(COLOR),
        "indices": _arr({"type": "integer", "minimum": 0}),
    },
)
_TEXT = _obj(
    "foxglove.TextPrimitive",
    {
        "pose": POSE,
        "billboard": {"type": "boolean"},
        "font_size": _num(),
        "scale_invariant": {"type": "boolean"},
        "color": COLOR,
        "text": {"type": "string"},
    },
)
_MODEL = _obj(
    "foxglove.ModelPrimitive",
    {
        "pose": POSE,
        "scale": VECTOR3,
        "color": COLOR,
        "override_color": {"type": "boolean"},
        "url": {"type": "string"},
        "media_type": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
)
SCENE_ENTITY = _obj(
    "foxglove.SceneEntity",
    {
        "timestamp": TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": DURATION,
        "frame_locked": {"type": "boolean"},
        "metadata": _arr(KEY_VALUE),
        "arrows": _arr(_ARROW),
        "cubes": _arr(_CUBE),
        "spheres": _arr(_SPHERE),
        "cylinders": _arr(_CYLINDER),
        "lines": _arr(_LINE),
        "triangles": _arr(_TRIANGLES),
        "texts": _arr(_TEXT),
        "models": _arr(_MODEL),
    },
)
SCENE_ENTITY_DELETION = _obj(
    "foxglove.SceneEntityDeletion",
    {
        "timestamp": TIME,
        "type": _enum("MATCHING_ID", "ALL"),
        "id": {"type": "string"},
    },
)
SCENE_UPDATE = _obj(
    "foxglove.SceneUpdate",
    {"deletions": _arr(SCENE_ENTITY_DELETION), "entities": _arr(SCENE_ENTITY)},
)
LOG = _obj(
    "foxglove.Log",
    {
        "timestamp": TIME,
        "level": _enum("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"),
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
)

VECTOR2 = _obj("foxglove.Vector2", {"x": _num(), "y": _num()})
_PACKED_FIELD = _obj(
    "foxglove.PackedElementField",
    {
        "name": {"type": "string"},
        "offset": {"type": "integer", "minimum": 0},
        "type": _enum("UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "FLOAT32", "FLOAT64"),
    },
)
GRID = _obj(
    "foxglove.Grid",
    {
        "timestamp": TIME,
        "frame_id": {"type": "string"},
        "pose": _obj("foxglove.Pose", POSE["properties"], description="Origin of the grid's corner (cell 0, row 0)"),
        "column_count": {"type": "integer", "minimum": 0},
        "cell_size": VECTOR2,
        "row_stride": {"type": "integer", "minimum": 0, "description": "bytes between rows"},
        "cell_stride": {"type": "integer", "minimum": 0, "description": "bytes between cells of a row"},
        "fields": _arr(_PACKED_FIELD),
        "data": {"type": "string", "contentEncoding": "base64", "description": "row-major cells, rows along +y"},
    },
)

# --- our own schemas -----------------------------------------------------------------------

CMD_VEL = _obj(
    "qsne.CmdVel",
    {
        "timestamp": TIME,
        "v_m_s": _num("forward velocity command (m/s)"),
        "w_rad_s": _num("yaw-rate command (rad/s), counterclockwise positive"),
    },
)
SEMANTIC_EVENT = _obj(
    "qsne.SemanticEvent",
    {
        "timestamp": TIME,
        "step": {"type": "integer", "minimum": 0},
        "triggered": {"type": "boolean", "description": "the semantic gate fired at this step"},
        "text": {"type": "string", "description": "the LLM's reading in force ('' if none)"},
    },
)
EPISODE = _obj(
    "qsne.Episode",
    {
        "episode": {"type": "integer", "minimum": 0},
        "start_time_ns": {"type": "integer", "minimum": 0},
        "num_steps": {"type": "integer", "minimum": 0},
        "dt_s": _num("simulated seconds per control step"),
    },
    description="Header of one evaluation episode; extra flat keys carry its outcome",
)


def train_metrics_schema(keys: list[str]) -> dict:
    """A flat object of numbers: the keys seen in the first message are listed (so Foxglove's
    Plot panel can autocomplete them), any later extra key is allowed too. A value is ``null``
    where the trainer logged a non-finite number (JSON has no NaN); the schema still says
    "number" because Foxglove's JSON-schema parser rejects a list of types."""
    return {
        "title": "qsne.TrainMetrics",
        "description": "One PPO update's metrics, reduced on device",
        "type": "object",
        "properties": {k: {"type": "number"} for k in keys},
        "additionalProperties": {"type": "number"},
    }


WELL_KNOWN: dict[str, dict] = {
    s["title"]: s
    for s in (
        LASER_SCAN,
        POSE_IN_FRAME,
        FRAME_TRANSFORM,
        SCENE_UPDATE,
        LOG,
        CMD_VEL,
        SEMANTIC_EVENT,
        EPISODE,
    )
}


def schema_bytes(schema: dict) -> bytes:
    """The Schema record's data: compact UTF-8 JSON."""
    return json.dumps(schema, separators=(",", ":")).encode()
