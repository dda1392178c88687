"""MuJoCo MJX, imported in this one place for the whole project.

mujoco-mjx tries its optional Warp backend at import and prints "Failed to import warp: ..."
and "Failed to import mujoco_warp: ..." to stdout when it is absent (it is here: the project
runs MJX on JAX). Those two lines are dropped; anything else the import prints is passed on.
"""

from __future__ import annotations

import contextlib
import io
import sys

_out = io.StringIO()
with contextlib.redirect_stdout(_out):
    from mujoco import mjx  # noqa: E402

for _line in _out.getvalue().splitlines():
    if not _line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:")):
        print(_line, file=sys.stdout)

__all__ = ["mjx"]
