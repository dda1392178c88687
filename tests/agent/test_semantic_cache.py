"""The semantic cache file format: round trip and every refusal of the loader."""

import hashlib
import json

import numpy as np
import pytest

from qsne_jax.agent import semantic_cache as sc
from qsne_jax.agent.semantic import KEY_DIM
from qsne_jax.agent.semantic_cache import tables_from_cache

MANIFEST = {
    "backend": "offline-test",
    "model": "none",
    "prompt_template": "Analyze laser scan summary ...",
    "prompt_hash": "abc123",
    "encoder": "test-encoder",
    "degradation": {"condition": "both", "p_drop": 0.5, "p_noise": 0.5, "noise_std_m": 2.0},
}


def make(tmp_path, k=5, e=8, name="cache.npz"):
    rng = np.random.default_rng(0)
    protos = rng.uniform(size=(k, KEY_DIM)).astype(np.float32)
    emb = rng.normal(size=(k, e)).astype(np.float32)
    failed = np.zeros(k, bool)
    failed[2] = True
    texts = [f"Obstacle {i} on the right at {i} m; turn left." for i in range(k)]
    fields = {"sector": ["right"] * k, "distance": [f"{i} m" for i in range(k)], "action": ["turn left"] * k}
    path = sc.save_cache(tmp_path / name, protos, emb, failed, texts, fields, MANIFEST)
    return path, protos, emb, failed


def raw_arrays(path):
    with np.load(path, allow_pickle=False) as z:
        return {n: z[n] for n in z.files}


def write_raw(path, arrays):
    np.savez(path, **arrays)
    return path


def test_round_trip(tmp_path):
    path, protos, emb, failed = make(tmp_path)
    c = sc.load_cache(path)
    np.testing.assert_array_equal(c.prototypes, protos)
    np.testing.assert_array_equal(c.embeddings, emb)
    np.testing.assert_array_equal(c.failed, failed)
    assert c.texts[3] == "Obstacle 3 on the right at 3 m; turn left." and c.field_distance[4] == "4 m"
    m = c.manifest
    assert (m["format_version"], m["k"], m["key_dim"], m["embed_dim"]) == (1, 5, KEY_DIM, 8)
    want = hashlib.sha256(protos.tobytes() + emb.tobytes() + failed.tobytes()).hexdigest()
    assert m["arrays_sha256"] == want
    assert m["backend"] == "offline-test" and "created" in m
    assert set(sc.MANIFEST_KEYS) <= set(m)
    # the file holds exactly the documented arrays, readable without pickles
    assert set(raw_arrays(path)) == set(sc.ARRAY_NAMES) | {"manifest_json"}
    # failed prototypes give the zero embedding
    t = tables_from_cache(c)
    assert np.all(np.asarray(t.embeddings)[2] == 0) and np.any(np.asarray(t.embeddings)[1] != 0)


def test_missing_file_names_path_and_builder(tmp_path):
    with pytest.raises(sc.CacheError, match=r"nope\.npz.*not found.*qsne build-cache"):
        sc.load_cache(tmp_path / "nope.npz")


def test_default_path():
    p = sc.default_cache_path()
    assert p.parts[-3:] == ("qsne_jax", "data", "semantic_cache.npz")


def test_missing_array(tmp_path):
    path, *_ = make(tmp_path)
    a = raw_arrays(path)
    del a["failed"]
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match=r"cache\.npz.*'failed' is missing"):
        sc.load_cache(path)


def test_wrong_dtype(tmp_path):
    path, *_ = make(tmp_path)
    a = raw_arrays(path)
    a["embeddings"] = a["embeddings"].astype(np.float64)
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match=r"'embeddings' must be .*float32"):
        sc.load_cache(path)


def test_wrong_shape(tmp_path):
    path, *_ = make(tmp_path)
    a = raw_arrays(path)
    a["failed"] = a["failed"][:3]
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match=r"'failed' must be \(5,\) bool"):
        sc.load_cache(path)


def test_wrong_key_dim(tmp_path):
    path, *_ = make(tmp_path)
    a = raw_arrays(path)
    a["prototypes"] = np.zeros((5, KEY_DIM - 2), np.float32)
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match=rf"key_dim {KEY_DIM - 2} != situation_key's dimension {KEY_DIM}"):
        sc.load_cache(path)
    with pytest.raises(sc.CacheError, match="key_dim"):
        sc.save_cache(tmp_path / "b.npz", np.zeros((2, 3), np.float32), np.zeros((2, 4)), [0, 0], ["a", "b"],
                      {f: ["x", "y"] for f in sc.FIELD_NAMES}, MANIFEST)


def test_hash_mismatch(tmp_path):
    path, *_ = make(tmp_path)
    a = raw_arrays(path)
    a["embeddings"] = a["embeddings"] + 1.0  # edited after the manifest was written
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match=r"cache\.npz: hash mismatch"):
        sc.load_cache(path)


def test_non_finite(tmp_path):
    path, *_ = make(tmp_path)
    a = raw_arrays(path)
    a["embeddings"][1, 1] = np.nan
    m = json.loads(str(a["manifest_json"]))
    m["arrays_sha256"] = sc.arrays_sha256(a["prototypes"], a["embeddings"], a["failed"])  # hash agrees
    a["manifest_json"] = np.array(json.dumps(m))
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match=r"'embeddings' has 1 non-finite"):
        sc.load_cache(path)


def test_manifest_count_mismatch_and_version(tmp_path):
    path, *_ = make(tmp_path)
    a = raw_arrays(path)
    m = json.loads(str(a["manifest_json"]))
    m["embed_dim"] = 384
    a["manifest_json"] = np.array(json.dumps(m))
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match=r"manifest embed_dim = 384 but the arrays have 8"):
        sc.load_cache(path)
    m["embed_dim"], m["format_version"] = 8, 2
    a["manifest_json"] = np.array(json.dumps(m))
    write_raw(path, a)
    with pytest.raises(sc.CacheError, match="format_version 2"):
        sc.load_cache(path)


def test_pickled_or_garbage_file(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, prototypes=np.array([object()], dtype=object))
    with pytest.raises(sc.CacheError, match=r"bad\.npz"):
        sc.load_cache(path)
    path.write_bytes(b"not a zip")
    with pytest.raises(sc.CacheError, match="cannot be read"):
        sc.load_cache(path)


def test_save_requires_manifest_keys_and_fields(tmp_path):
    args = (np.zeros((1, KEY_DIM)), np.zeros((1, 4)), [False], ["t"])
    with pytest.raises(sc.CacheError, match="manifest lacks"):
        sc.save_cache(tmp_path / "c.npz", *args, {f: ["x"] for f in sc.FIELD_NAMES}, {"backend": "x"})
    with pytest.raises(sc.CacheError, match="fields missing"):
        sc.save_cache(tmp_path / "c.npz", *args, {"sector": ["x"]}, MANIFEST)
