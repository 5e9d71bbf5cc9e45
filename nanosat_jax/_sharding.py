"""A batch split across the local devices, each computing its share (`jax.shard_map`).

Why a module of its own: on several devices (``jax_num_cpu_devices``: one per core) XLA's
automatic partitioning runs the library's data-dependent loops — the descent's gathered subsets
of samples near a separatrix, the full model's lane blocks sorted by step count — on the whole
batch on every device. The studies' blocks, the H* estimators and the full model map their batch
elements independently, so each device can run the same function on its own share instead.
"""

from __future__ import annotations

from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["AXIS", "split_batch"]

AXIS = "samples"
"""Name of the mesh axis over the local devices (the studies' `jax.sharding.Mesh` uses it too)."""


def split_batch(fn: Callable[[Any, Any], Any], batched: Any, replicated: Any = ()) -> Any:
    """``fn(batched, replicated)``, the leading axis of every leaf of ``batched`` split across the local devices.

    ``fn`` must map the rows of ``batched`` independently and return a pytree of arrays with the
    same leading axis; ``replicated`` (any pytree: its arrays go to every device, the rest is
    static) is passed whole. The batch is padded with copies of its last row to a multiple of the
    device count, and the padding is dropped from the outputs. On one device, or inside a caller's
    split (a manual mesh axis is set), this is ``fn(batched, replicated)`` itself. The values equal
    the one-device ones to rounding: XLA vectorizes a share's shape differently.
    """
    devices = jax.local_devices()
    if len(devices) == 1 or jax.sharding.get_abstract_mesh().manual_axes:
        return fn(batched, replicated)
    n = jax.tree.leaves(batched)[0].shape[0]
    pad = -n % len(devices)
    fill = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x  # noqa: E731
    dynamic, static = eqx.partition(replicated, eqx.is_array)
    spec = jax.sharding.PartitionSpec(AXIS)
    mesh = jax.sharding.Mesh(np.array(devices), (AXIS,))
    # check_vma=False: the loops' carries mix per-device and replicated values.
    share = jax.shard_map(lambda b, d: fn(b, eqx.combine(d, static)), mesh=mesh,
                          in_specs=(spec, jax.sharding.PartitionSpec()), out_specs=spec, check_vma=False)
    return jax.tree.map(lambda x: x[:n], share(jax.tree.map(fill, batched), dynamic))
