"""(α_max, β̄) of a large batch of separation states by the closed form, blockwise and sharded."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import ArrayLike, Float, Array

from .oscillation import Oscillation, Scalar

__all__ = ["SEPARATION_BLOCK", "separation_outputs"]

SEPARATION_BLOCK = 4096
"""Default block size of `separation_outputs` (elements evaluated together): 32 KiB an array.
Most of the closed form's time on XLA:CPU is its kernels reading and writing intermediate arrays;
cache-sized blocks avoid streaming every intermediate through memory (benchmarks/bench_averaging.py
measures the choice)."""


@functools.partial(jax.jit, static_argnames=("block", "mesh"))
def separation_outputs(
    alpha0: Scalar,
    alpha_dot0: Scalar,
    omega_perp0: Scalar,
    R: Scalar,
    a: Scalar,
    coeffs: Float[ArrayLike, "n+1"],
    block: int = SEPARATION_BLOCK,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """(α_max, β̄) of ``Oscillation.from_initial_state(...)`` for a batch, evaluated blockwise.

    The same values as ``o.alpha_max`` (rad) and ``o.mean_ballistic_coefficient(coeffs)`` (the
    units of ``coeffs``, m²/kg), and the same derivatives, but large batches are evaluated in
    blocks of ``block`` elements by a loop: the ~60 kernels of the closed form then work on
    cache-resident arrays instead of streaming every intermediate of the whole batch through
    memory. ``coeffs`` (a_σ0, …, a_σn) must not be batched.

    ``mesh``: a `jax.sharding.Mesh` whose devices share the blocks (`jax.shard_map`; each device
    loops over its own). On a CPU, ``jax.config.update("jax_num_cpu_devices", os.cpu_count())``
    before the first computation gives one device per core, and a mesh over them keeps every
    core busy: ~1.6× the single-device rate on 2 cores, where XLA's threading inside kernels
    uses the second core only part of the time. The values do not depend on the mesh.

    Compiled on its first call for each shape, block and mesh (no need to wrap it in `jax.jit`).
    """
    if block < 1:
        raise ValueError(f"block must be a positive number of elements, got {block}")
    coeffs = jnp.asarray(coeffs, jnp.float64)
    xs = jnp.broadcast_arrays(*(jnp.asarray(v, jnp.float64) for v in (alpha0, alpha_dot0, omega_perp0, R, a)))
    shape, size = xs[0].shape, xs[0].size

    def one(al, ad, wp, R_, a_, c):
        o = Oscillation.from_initial_state(al, ad, wp, R_, a_)
        return o.alpha_max, o.mean_ballistic_coefficient(c)

    def blocks(*v):
        # Block i reads and writes elements [i·block, (i + 1)·block) in place (no padded copies of
        # the batch); dynamic_slice clamps the last block's start, so it ends at the batch's end,
        # overlapping its predecessor, whose values it rewrites identically.
        *v, c = v
        n = v[0].shape[0]
        if n <= block:
            return one(*v, c)

        def body(i, out):
            start = jnp.minimum(i * block, n - block)
            res = one(*(jax.lax.dynamic_slice(u, (start,), (block,)) for u in v), c)
            return tuple(jax.lax.dynamic_update_slice(o, r, (start,)) for o, r in zip(out, res))

        return jax.lax.fori_loop(0, -(-n // block), body, (jnp.zeros_like(v[0]), jnp.zeros_like(v[0])))

    if mesh is None:
        out = blocks(*(v.ravel() for v in xs), coeffs)
    else:
        # Each device maps the blocks of its own part; the batch is padded (repeating its first
        # state) only to a multiple of the device count.
        pad = -size % mesh.devices.size
        flat = [jnp.concatenate([v.ravel(), jnp.broadcast_to(v.ravel()[:1], (pad,))]) if pad else v.ravel() for v in xs]
        spec = jax.sharding.PartitionSpec(mesh.axis_names)
        out = jax.shard_map(blocks, mesh=mesh, in_specs=(spec,) * 5 + (jax.sharding.PartitionSpec(),),
                            out_specs=(spec, spec))(*flat, coeffs)
    return tuple(o[:size].reshape(shape) for o in out)
