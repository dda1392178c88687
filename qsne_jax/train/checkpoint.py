"""Checkpoints: a pytree as one ``.npz`` of its leaves plus a JSON manifest. No pickle.

Layout of ``ckpt_<update>.npz``:
  ``__manifest__``  0-d unicode: JSON {"format": 1, "meta": {...}, "leaves": [{"path", "shape",
                    "dtype"}, ...]} in ``jax.tree_util`` flattening order
  ``leaf_00000``... one array per leaf

Loading needs a template of the same structure (``jax.eval_shape`` of the init function is
enough): every leaf is checked for presence, shape and dtype, and a mismatch names the leaf.
Writes go to a temporary file renamed into place, so a crash never leaves a torn checkpoint
under the final name.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from qsne_jax.errors import QsneError

FORMAT = 1


class CheckpointError(QsneError):
    """A run folder or checkpoint that is missing, incomplete or from another config."""


def _leaves(tree: Any) -> tuple[list[str], list[Any], Any]:
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return [jax.tree_util.keystr(p) for p, _ in flat], [x for _, x in flat], treedef


def save(path: str | Path, tree: Any, meta: dict | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names, leaves, _ = _leaves(tree)
    arrays = {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    manifest = dict(
        format=FORMAT,
        meta=meta or {},
        leaves=[dict(path=n, shape=list(a.shape), dtype=str(a.dtype)) for n, a in zip(names, arrays.values())],
    )
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez(tmp, __manifest__=np.array(json.dumps(manifest)), **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def read_meta(path: str | Path) -> dict:
    return _open(Path(path))[1]["meta"]


def _open(path: Path):
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        npz = np.load(path, allow_pickle=False)
        manifest = json.loads(str(npz["__manifest__"]))
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as e:
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt?): {e}") from e
    if manifest.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {manifest.get('format')!r}, expected {FORMAT}")
    return npz, manifest


def _leaf(path: Path, npz, i: int, got: dict, want: Any) -> np.ndarray:
    """Stored leaf ``i`` (manifest entry ``got``), checked against ``want``'s shape and dtype."""
    shape, dtype = tuple(np.shape(want)), np.dtype(want.dtype)
    if tuple(got["shape"]) != shape or np.dtype(got["dtype"]) != dtype:
        raise CheckpointError(
            f"{path}: {got['path']} has shape {tuple(got['shape'])} {got['dtype']}, this config needs {shape} {dtype}"
        )
    try:
        return npz[f"leaf_{i:05d}"]
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as e:
        raise CheckpointError(f"{path}: {got['path']} unreadable (truncated?): {e}") from e


def load(path: str | Path, template: Any) -> tuple[Any, dict]:
    """Load into the structure of ``template`` (arrays or ``ShapeDtypeStruct``s)."""
    path = Path(path)
    npz, manifest = _open(path)
    names, leaves, treedef = _leaves(template)
    stored = manifest["leaves"]
    if len(stored) != len(names):
        raise CheckpointError(
            f"{path}: holds {len(stored)} arrays but this config's state has {len(names)}: "
            "it was written by a different config or code version"
        )
    out = []
    for i, (name, want, got) in enumerate(zip(names, leaves, stored)):
        if got["path"] != name:
            raise CheckpointError(f"{path}: leaf {i} is {got['path']}, expected {name} (different state layout)")
        out.append(_leaf(path, npz, i, got, want))
    return jax.tree_util.tree_unflatten(treedef, out), manifest["meta"]


def load_subtree(path: str | Path, prefix: str, template: Any) -> tuple[Any, dict]:
    """Load only the leaves under ``prefix`` (a key path such as ".params") into the structure
    of ``template``, the subtree alone; same checks as ``load``."""
    path = Path(path)
    npz, manifest = _open(path)
    index = {leaf["path"]: (i, leaf) for i, leaf in enumerate(manifest["leaves"])}
    names, leaves, treedef = _leaves(template)
    held = sorted(n for n in index if n.startswith(prefix) and n[len(prefix):len(prefix) + 1] in ("[", "."))
    if sorted(prefix + n for n in names) != held:
        raise CheckpointError(f"{path}: its {prefix} holds {len(held)} arrays unlike this config's {len(names)} "
                              "(written by a different config or code version)")
    out = [_leaf(path, npz, *index[prefix + name], want) for name, want in zip(names, leaves)]
    return jax.tree_util.tree_unflatten(treedef, out), manifest["meta"]


def stored_shape(path: str | Path, leaf: str) -> tuple[int, ...] | None:
    """Shape of the stored leaf named ``leaf`` (a key path), or None if it holds none."""
    for got in _open(Path(path))[1]["leaves"]:
        if got["path"] == leaf:
            return tuple(got["shape"])
    return None


def _by_update(run_dir: str | Path) -> list[Path]:
    return sorted(Path(run_dir, "checkpoints").glob("ckpt_*.npz"), key=lambda p: int(p.stem.split("_")[1]))


def latest(run_dir: str | Path) -> Path | None:
    """The newest ``ckpt_*.npz`` of a run folder (by update number), or None."""
    ckpts = _by_update(run_dir)
    return ckpts[-1] if ckpts else None


def prune(run_dir: str | Path, keep: int) -> None:
    """Delete all but the newest ``keep`` checkpoints of a run folder."""
    for p in _by_update(run_dir)[:-keep]:
        p.unlink()
