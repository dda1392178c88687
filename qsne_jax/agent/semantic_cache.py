"""The semantic cache file: one ``.npz`` (``np.savez``, read with ``allow_pickle=False``).

Arrays (K prototypes, D = ``semantic.KEY_DIM`` = 38, E = the sentence-embedding width):
  prototypes     (K, D) float32  situation keys (``semantic.situation_key``) of the codebook
  embeddings     (K, E) float32  sentence embedding of the LLM's answer per prototype
  failed         (K,)   bool     the LLM call failed; that prototype gives the zero embedding
  texts          (K,)   unicode  the LLM's answer
  field_sector, field_distance, field_action  (K,) unicode  fields regex-parsed from the answer
  manifest_json  ()     unicode  JSON object with keys
      format_version (1), backend, model, prompt_template, prompt_hash, encoder, k, key_dim,
      embed_dim, degradation, created, arrays_sha256
    where arrays_sha256 = sha256 hex of prototypes.tobytes() + embeddings.tobytes() +
    failed.tobytes() (in that order, C order, the dtypes above).

``save_cache`` computes k, key_dim, embed_dim, arrays_sha256 and format_version itself (and
``created`` when the caller gives none). ``load_cache`` checks everything and raises
``CacheError`` naming the file and the problem. The shipped cache is ``default_cache_path()``
(qsne_jax/data/semantic_cache.npz), built by ``qsne build-cache``.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np

from qsne_jax.agent.semantic import KEY_DIM, SemanticTables, dummy_tables
from qsne_jax.config import Config
from qsne_jax.errors import QsneError

FORMAT_VERSION = 1
FIELD_NAMES = ("sector", "distance", "action")
ARRAY_NAMES = ("prototypes", "embeddings", "failed", "texts") + tuple(f"field_{f}" for f in FIELD_NAMES)
# Manifest keys the caller of save_cache must give; the others are computed here.
CALLER_MANIFEST_KEYS = ("backend", "model", "prompt_template", "prompt_hash", "encoder", "degradation")
MANIFEST_KEYS = (
    "format_version", "backend", "model", "prompt_template", "prompt_hash", "encoder",
    "k", "key_dim", "embed_dim", "degradation", "created", "arrays_sha256",
)


class CacheError(QsneError):
    """A semantic cache file is missing or malformed; the message names the file and the problem."""


class SemanticCache(NamedTuple):
    prototypes: np.ndarray  # (K, D) float32
    embeddings: np.ndarray  # (K, E) float32
    failed: np.ndarray  # (K,) bool
    texts: np.ndarray  # (K,) unicode
    field_sector: np.ndarray  # (K,) unicode
    field_distance: np.ndarray  # (K,) unicode
    field_action: np.ndarray  # (K,) unicode
    manifest: dict


def default_cache_path() -> Path:
    """qsne_jax/data/semantic_cache.npz inside the installed package."""
    return Path(__file__).resolve().parent.parent / "data" / "semantic_cache.npz"


def arrays_sha256(prototypes: np.ndarray, embeddings: np.ndarray, failed: np.ndarray) -> str:
    """sha256 hex of prototypes.tobytes() + embeddings.tobytes() + failed.tobytes()."""
    h = hashlib.sha256()
    for a in (prototypes, embeddings, failed):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _check_arrays(where: str, prototypes, embeddings, failed, texts, fields: Mapping[str, np.ndarray]) -> None:
    def bad(msg: str) -> CacheError:
        return CacheError(f"semantic cache {where}: {msg}")

    if prototypes.dtype != np.float32 or prototypes.ndim != 2:
        raise bad(f"'prototypes' must be (K, {KEY_DIM}) float32, got {prototypes.shape} {prototypes.dtype}")
    k = prototypes.shape[0]
    if k < 1:
        raise bad("'prototypes' is empty (K = 0)")
    if prototypes.shape[1] != KEY_DIM:
        raise bad(
            f"key_dim {prototypes.shape[1]} != situation_key's dimension {KEY_DIM}; "
            "the cache was built for another key layout, rebuild it with `qsne build-cache`"
        )
    if embeddings.dtype != np.float32 or embeddings.ndim != 2 or embeddings.shape[0] != k:
        raise bad(f"'embeddings' must be ({k}, E) float32, got {embeddings.shape} {embeddings.dtype}")
    if embeddings.shape[1] < 1:
        raise bad("'embeddings' has zero width")
    if failed.dtype != np.bool_ or failed.shape != (k,):
        raise bad(f"'failed' must be ({k},) bool, got {failed.shape} {failed.dtype}")
    for name, a in [("texts", texts)] + [(f"field_{n}", fields[n]) for n in FIELD_NAMES]:
        if a.dtype.kind != "U" or a.shape != (k,):
            raise bad(f"'{name}' must be ({k},) unicode strings, got {a.shape} {a.dtype}")
    if not np.all(np.isfinite(prototypes)):
        raise bad(f"'prototypes' has {int(np.sum(~np.isfinite(prototypes)))} non-finite values")
    if not np.all(np.isfinite(embeddings)):
        raise bad(f"'embeddings' has {int(np.sum(~np.isfinite(embeddings)))} non-finite values")


def save_cache(
    path: str | os.PathLike,
    prototypes,
    embeddings,
    failed,
    texts: Sequence[str],
    fields: Mapping[str, Sequence[str]],
    manifest: Mapping[str, Any],
) -> Path:
    """Write a cache file (atomically: a temporary file renamed over ``path``).

    Args:
      path: target file; must end in ``.npz``.
      prototypes: (K, KEY_DIM) situation keys; embeddings: (K, E); failed: (K,) bool.
      texts: K answers; fields: {"sector", "distance", "action"} -> K strings each.
      manifest: at least backend, model, prompt_template, prompt_hash, encoder, degradation
        (JSON-serialisable); created is filled in (UTC ISO 8601) when absent.
    Returns:
      The path written.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise CacheError(f"semantic cache {path}: the file name must end in .npz")
    protos = np.asarray(prototypes, np.float32)
    emb = np.asarray(embeddings, np.float32)
    fail = np.asarray(failed, bool)
    missing_fields = [f for f in FIELD_NAMES if f not in fields]
    if missing_fields:
        raise CacheError(f"semantic cache {path}: fields missing {missing_fields} (need {list(FIELD_NAMES)})")
    txt = np.asarray(list(texts), dtype=str).reshape(-1)
    flds = {f: np.asarray(list(fields[f]), dtype=str).reshape(-1) for f in FIELD_NAMES}
    _check_arrays(str(path), protos, emb, fail, txt, flds)
    missing = [k for k in CALLER_MANIFEST_KEYS if k not in manifest]
    if missing:
        raise CacheError(f"semantic cache {path}: manifest lacks {missing}")
    man = dict(manifest)
    man.setdefault("created", datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    man.update(
        format_version=FORMAT_VERSION,
        k=int(protos.shape[0]),
        key_dim=int(protos.shape[1]),
        embed_dim=int(emb.shape[1]),
        arrays_sha256=arrays_sha256(protos, emb, fail),
    )
    arrays = {"prototypes": protos, "embeddings": emb, "failed": fail, "texts": txt}
    arrays.update({f"field_{f}": flds[f] for f in FIELD_NAMES})
    arrays["manifest_json"] = np.array(json.dumps(man, sort_keys=True))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".npz", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_cache(path: str | os.PathLike | None = None) -> SemanticCache:
    """Read and validate a cache file (default: ``default_cache_path()``).

    Raises ``CacheError`` naming the file for: missing file, unreadable file, missing array,
    wrong shape or dtype, key_dim other than ``semantic.KEY_DIM``, bad manifest, hash mismatch,
    non-finite values.
    """
    path = Path(path) if path is not None else default_cache_path()
    if not path.is_file():
        hint = ""
        if path == default_cache_path():
            hint = " (the packaged cache has not been built yet)"
        raise CacheError(
            f"semantic cache {path}: file not found{hint}; build it with `qsne build-cache` "
            "or set semantic.cache_path"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {name: z[name] for name in z.files}
    except Exception as e:  # zip/format errors, pickled object arrays
        raise CacheError(f"semantic cache {path}: cannot be read as an .npz without pickles: {e}") from e
    for name in ARRAY_NAMES + ("manifest_json",):
        if name not in data:
            raise CacheError(f"semantic cache {path}: array '{name}' is missing (has {sorted(data)})")
    mj = data["manifest_json"]
    if mj.shape != () or mj.dtype.kind != "U":
        raise CacheError(f"semantic cache {path}: 'manifest_json' must be a 0-d unicode string")
    try:
        manifest = json.loads(str(mj))
    except json.JSONDecodeError as e:
        raise CacheError(f"semantic cache {path}: 'manifest_json' is not valid JSON: {e}") from e
    if not isinstance(manifest, dict):
        raise CacheError(f"semantic cache {path}: 'manifest_json' must be a JSON object")
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise CacheError(f"semantic cache {path}: manifest lacks keys {missing}")
    if manifest["format_version"] != FORMAT_VERSION:
        raise CacheError(
            f"semantic cache {path}: format_version {manifest['format_version']!r}, this code reads {FORMAT_VERSION}"
        )
    protos, emb, fail = data["prototypes"], data["embeddings"], data["failed"]
    fields = {f: data[f"field_{f}"] for f in FIELD_NAMES}
    _check_arrays(str(path), protos, emb, fail, data["texts"], fields)
    for key, actual in (("k", protos.shape[0]), ("key_dim", protos.shape[1]), ("embed_dim", emb.shape[1])):
        if manifest[key] != actual:
            raise CacheError(f"semantic cache {path}: manifest {key} = {manifest[key]!r} but the arrays have {actual}")
    digest = arrays_sha256(protos, emb, fail)
    if manifest["arrays_sha256"] != digest:
        raise CacheError(
            f"semantic cache {path}: hash mismatch (manifest {manifest['arrays_sha256'][:12]}..., "
            f"arrays {digest[:12]}...): the arrays were changed after the manifest was written"
        )
    return SemanticCache(
        protos, emb, fail, data["texts"], fields["sector"], fields["distance"], fields["action"], manifest
    )


def tables_from_cache(cache) -> SemanticTables:
    """``SemanticCache`` -> SemanticTables (failed prototypes get zero embedding)."""
    emb = np.where(cache.failed[:, None], 0.0, cache.embeddings).astype(np.float32)
    return SemanticTables(jnp.asarray(cache.prototypes), jnp.asarray(emb), jnp.asarray(cache.failed))


def load_tables(cfg: Config) -> SemanticTables:
    """Tables for ``cfg``: the cache file (``cfg.semantic.cache_path``, or the packaged default)
    when the semantic mode is on, else a 1-prototype zero placeholder (never looked at)."""
    if cfg.semantic.mode == "off":
        return dummy_tables()
    return tables_from_cache(load_cache(cfg.semantic.cache_path or default_cache_path()))
