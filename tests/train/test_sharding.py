"""The env batch sharded over two (virtual CPU) devices with shard_map: the same program trains,
the replay still reproduces the rollout, params stay replicated, and the chunk compiles once
although init leaves the state on one device."""

import json
import os
import subprocess
import sys
from pathlib import Path

from qsne_jax.devices import set_host_device_count
from conftest import PAPER_SMALL

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = """
import json, logging, sys
import jax, numpy as np
compiles = []
class Count(logging.Handler):
    def emit(self, record):
        compiles.append(record.getMessage().startswith("Compiling jit(chunk)"))
logging.getLogger("jax._src.interpreters.pxla").addHandler(Count(logging.WARNING))
jax.config.update("jax_log_compiles", True)
from qsne_jax.config import load_config
from qsne_jax.train.loop import Trainer
tr = Trainer(load_config("paper", json.loads(sys.argv[1])), [0, 1])
ts, m = tr.run_updates(tr.init(), 2)
ts2, _ = tr.run_updates(ts, 2)
m = jax.tree.map(np.asarray, m)
shards = [np.asarray(s.data) for s in jax.tree.leaves(ts.params)[0].addressable_shards]
print(json.dumps(dict(
    devices=tr.n_devices,
    obs_spec=str(ts.runner.env.obs.sharding.spec),
    ratio_dev=float(m["first_minibatch_ratio_max_dev"].max()),
    finite=bool(all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(ts.params))),
    replicated=bool(all(np.array_equal(shards[0], s) for s in shards[1:])),
    steps=m["step"].tolist(),
    chunk_compiles=sum(compiles),
    steps_after=np.asarray(ts2.env_steps).tolist(),
)))
"""


def test_two_devices(tiny_train):
    env = dict(os.environ, QSNE_JAX_CACHE=str(ROOT / ".jax_cache"))
    set_host_device_count(2, env)  # keeps conftest's -O0
    code = "import jax; jax.config.update('jax_compilation_cache_dir', %r)\n" % str(ROOT / ".jax_cache") + SCRIPT
    out = subprocess.run([sys.executable, "-c", code, json.dumps(list(PAPER_SMALL) + tiny_train)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 2
    assert "'dev'" in r["obs_spec"]
    assert r["ratio_dev"] < 1e-5
    assert r["finite"] and r["replicated"]
    assert r["steps"] == [[32, 64], [32, 64]]
    assert r["steps_after"] == [128, 128]
    assert r["chunk_compiles"] == 1  # the second call takes the sharded state it returned
