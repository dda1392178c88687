"""The compiled program a run loop (``train/loop.train``) drives, shared by the PPO and TD3
trainers: per-seed init, and chunks of ``n`` updates of all seeds as one jitted program.

Placement: the chunk program takes the train state where ``place`` puts it
(``state_shardings``), which is where it returns it: on several devices the env axis split over
them and the rest replicated. Fed an init state on one device, jit compiled the whole chunk a
second time at the second call, when the state came back sharded (the second 13-update chunk
of qsne.toml took 61.0 s instead of 12.9 s, cold; experiments/bench_start.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P, SingleDeviceSharding

from qsne_jax.compile_cache import jit_once
from qsne_jax.config import Config


class ChunkedTrainer:
    """Subclasses set ``env``, ``auto``, ``n_updates``, ``samples_per_update`` and define
    ``init_params_one(key)``, ``init_one(key, params)`` and ``update(ts, axis)`` (one update of
    one seed's state; ``axis`` names the device axis of a sharded program, else None)."""

    keep_checkpoints = None  # all

    def __init__(self, cfg: Config, seeds: list[int]):
        self.cfg = cfg
        self.seeds = list(seeds)
        self._chunks: dict[int, object] = {}
        self._template = None
        self._shardings = None

    # --- per-seed state -----------------------------------------------------------------------

    def seed_keys(self) -> jax.Array:
        return jnp.stack([jax.random.PRNGKey(s) for s in self.seeds])

    def init_params(self):
        """Params stacked over seeds (S, ...), one seed at a time: each seed's draws (the
        orthogonal init's QR among them) are exactly those of a one-seed run."""
        one = jit_once(self.init_params_one)
        return jax.tree.map(lambda *xs: jnp.stack(xs), *[one(k) for k in self.seed_keys()])

    def init(self):
        """(S, ...) train states, one per seed."""
        return jit_once(jax.vmap(self.init_one))(self.seed_keys(), self.init_params())

    def state_template(self):
        """Shapes and dtypes of ``init()`` without running it (for loading checkpoints)."""
        if self._template is None:
            keys = self.seed_keys()
            params = jax.eval_shape(jax.vmap(self.init_params_one), keys)
            self._template = jax.eval_shape(jax.vmap(self.init_one), keys, params)
        return self._template

    # --- devices ------------------------------------------------------------------------------

    @property
    def n_devices(self) -> int:
        """Devices the program runs on (1 unless a subclass shards)."""
        return 1

    def state_spec(self, template):
        """PartitionSpec per leaf of the train state for a sharded program (n_devices > 1)."""
        raise NotImplementedError

    def _mesh(self) -> Mesh:
        return Mesh(np.array(jax.devices()[: self.n_devices]), ("dev",))

    def state_shardings(self):
        """Sharding per leaf of the train state, where the chunk program takes and returns it."""
        if self._shardings is None:
            template = self.state_template()
            if self.n_devices == 1:
                one = SingleDeviceSharding(jax.devices()[0])
                self._shardings = jax.tree.map(lambda _: one, template)
            else:
                mesh = self._mesh()
                self._shardings = jax.tree.map(lambda s: NamedSharding(mesh, s), self.state_spec(template),
                                               is_leaf=lambda x: isinstance(x, P))
        return self._shardings

    def place(self, ts):
        """``ts`` (an init state, a loaded checkpoint) where the chunk program expects it."""
        return jax.device_put(ts, self.state_shardings())

    # --- the chunk program --------------------------------------------------------------------

    def chunk_fn(self, k: int):
        """Jitted ``f(states, n) -> (states, metrics of (S, k))`` running the first ``n`` <= ``k``
        updates of all seeds (``n`` an int32 scalar; metric columns from ``n`` on are zeros).

        ``n`` is a value, not a shape, so a run whose update count is not a multiple of its
        chunk size runs its last, shorter chunk in the same compiled program: with a static
        count the last chunk compiled a second program (~40 s of a protocol run of qsne.toml,
        391 updates in chunks of 5). With several devices the program is a ``shard_map`` over
        the env axis (``state_spec``): params, optimizer state and metrics replicated, gradients
        ``pmean``ed by ``update``."""
        if k not in self._chunks:
            axis = "dev" if self.n_devices > 1 else None
            # jitted so that it is traced once: the loop body below meets the trace that gave the
            # metric buffers their shapes (a second trace of the update took 2.6-4.6 s)
            update = jax.jit(self.update, static_argnums=1)

            def chunk(ts, n):
                shapes = jax.eval_shape(lambda t: update(t, axis)[1], ts)

                def body(carry):
                    i, ts, rows = carry
                    ts, m = update(ts, axis)
                    rows = jax.tree.map(lambda r, x: jax.lax.dynamic_update_index_in_dim(r, x, i, 0), rows, m)
                    return i + 1, ts, rows

                rows = jax.tree.map(lambda s: jnp.zeros((k, *s.shape), s.dtype), shapes)
                _, ts, rows = jax.lax.while_loop(lambda c: c[0] < n, body, (jnp.int32(0), ts, rows))
                return ts, jax.tree.map(lambda m: m.T, rows)  # (k, S) -> (S, k)

            if axis is not None:
                spec = self.state_spec(self.state_template())
                chunk = jax.shard_map(chunk, mesh=self._mesh(), in_specs=(spec, P()), out_specs=(spec, P()), check_vma=False)
            self._chunks[k] = jax.jit(chunk)
        return self._chunks[k]

    def run_updates(self, ts, n: int):
        """``n`` >= 1 updates of ``ts`` (placed first) in the chunk program of
        ``log.updates_per_chunk`` updates (of ``n``, if more): (states, metrics of (S, n))."""
        if n < 1:
            raise ValueError(f"run_updates: n={n} must be >= 1")
        k = max(n, self.cfg.log.updates_per_chunk)
        ts, metrics = self.chunk_fn(k)(self.place(ts), jnp.int32(n))
        return ts, jax.tree.map(lambda m: m[:, :n], metrics)
