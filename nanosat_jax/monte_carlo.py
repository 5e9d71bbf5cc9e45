"""Monte Carlo studies of α_max and β̄ at separation and during descent — the motion is never integrated.

Each sample's motion constants come from its separation state; the closed-form core
(`closed_form.Oscillation`) gives α_max and β̄ at separation, and the averaged drift equation of
`descent` (the adiabatic invariant J in differential form, R and G fixed, a(H) growing) gives them
at any lower altitude: one scalar equation per sample on the altitude grid. The averaged descent, eq. (2) with β̄(H):

    dH/dt = −2 β̄(H) q(H) V(H) / g(H),   t(H) = ∫_H^{H0} dH' / |dH/dt|,

is integrated on the altitude grid exactly for a piecewise-exponential 1/|dH/dt| (logarithmic-mean
rule), accurate for any smooth density profile at kilometre spacing.

Reproducibility: samples are drawn in fixed blocks of `BLOCK` with keys ``fold_in(key, block)``,
so results depend only on (key, n), not on the chunk size, the device count or a resumed run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import warnings
from pathlib import Path
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray
from tqdm.auto import tqdm

from . import _checks, _io, descent, full_model, provenance, statistics, validity
from ._sharding import AXIS, split_batch
from ._xla_cpu import materialize
from .atmosphere import USSA76, Atmosphere
from .ballistic import BallisticModel, CosSeries, ballistic_model, check_model
from .closed_form import SEPARATION_BLOCK, Oscillation
from .orbit import circular_velocity, dynamic_pressure, gravity
from .sampling import SeparationSampler, SeparationStates

__all__ = [
    "ALPHA_GRID",
    "BETA_BINS",
    "beta_grid",
    "BLOCK",
    "descent_outputs",
    "descent_study",
    "MAX_SAMPLES",
    "MIN_BATCH",
    "MODELS",
    "oscillation_at_separation",
    "OUTPUT_NAMES",
    "run_chunks",
    "sample_block",
    "SAMPLE_UNITS",
    "separation_outputs",
    "separation_study",
    "StudyResult",
    "TIME_GRID",
]

if TYPE_CHECKING:
    from .satellite import Satellite
    from .space_weather import DrawnStates, SolarActivity, WithActivity

BLOCK = 65_536
"""Samples per PRNG block (the unit of chunking, checkpointing and sharding)."""


def sample_block(
    sampler: SeparationSampler | WithActivity, key: PRNGKeyArray, block: int, n: int
) -> SeparationStates | DrawnStates:
    """Block number ``block`` of the sample stream, truncated to ``n`` ≤ BLOCK samples."""
    _checks.check_count("block", block, 0)
    _checks.check_count("n", n, 1, BLOCK)
    return _block_draws(sampler, key, block, n, BLOCK)


def _block_draws(sampler, key, block, n, draws):
    # `sample_block` without the checks, for a traced ``block`` inside a compiled study block;
    # ``draws`` (= BLOCK, read by the caller) is part of the program, not a global read at trace.
    return jax.tree.map(lambda x: x[:n], sampler.sample(jax.random.fold_in(key, block), draws))


def oscillation_at_separation(
    satellite: Satellite, states: SeparationStates, H: Float[ArrayLike, ""], atmosphere: Atmosphere
) -> Oscillation:
    """The closed-form oscillation of every sample at altitude H (m), built without forming E.

    The flow direction is fixed in the closed form, so it takes the rates relative to the orbital
    frame (`SeparationStates.relative_rates`).
    """
    return states.oscillation(satellite, H, atmosphere)


def separation_outputs(
    satellite: Satellite,
    states: SeparationStates,
    H: Float[ArrayLike, ""],
    atmosphere: Atmosphere,
    ballistic: BallisticModel | None = None,
) -> dict:
    """Per-sample α_max (rad), α_min (rad), β̄ (m²/kg), period (s), R, G (rad/s), stabilized and
    converged (the roots of the energy cubic, `closed_form.roots.ROOT_RESIDUAL`).

    β̄ is ``ballistic.mean`` (`ballistic.BallisticModel`; None: eq. (6) on the satellite's series)."""
    osc = oscillation_at_separation(satellite, states, H, atmosphere)
    return {
        "alpha_max": osc.alpha_max,
        "alpha_min": osc.alpha_min,
        "beta_bar": ballistic_model(satellite, ballistic).mean(osc),
        "period": osc.period,
        "R": osc.R,
        "G": osc.G,
        "stabilized": osc.stabilized,
        "converged": osc.converged,
    }


def _log_mean(x, y):
    """(x − y)/(ln x − ln y), the exact mean of an exponential between two values; x at x = y."""
    r = y / x
    close = jnp.abs(r - 1.0) < 1e-6
    safe = jnp.where(close, 2.0, r)
    return jnp.where(close, x * (1.0 + 0.5 * (r - 1.0)), x * (safe - 1.0) / jnp.log(safe))


def descent_outputs(
    satellite: Satellite,
    states: SeparationStates,
    heights: Float[Array, " h"],
    atmosphere: Atmosphere,
    ballistic: BallisticModel | None = None,
    substeps: int = 1,
    coupling: str = "drag",
    model: "full_model.FullModel | None" = None,
) -> dict:
    """α_max(H), β̄(H) and the time t(H) (s) to descend from heights[0] to each height (m).

    ``heights`` must be decreasing, heights[0] the separation altitude. Shapes (n, h);
    ``converged`` (n,): the separation oscillation's roots and every constant-action solve of the
    sample's path converged.
    α_max(H) follows the adiabatic drift equation of `descent` (RK4 in ln|a| with ``substeps``
    steps per grid interval, Newton-corrected on the action near separatrix crossings).
    ``coupling="drag"`` (default) accounts for the descent rate depending on the phase of the
    oscillation (Ḣ ∝ β(α)), which makes J drift at first order; ``"article"`` holds J fixed as
    the article does. The direct integration of eqs. (1)+(2) in the tests agrees with the first
    and not with the second. ``ballistic``: the β(α) model (`ballistic.BallisticModel`) of the
    coupling and of β̄; None: the satellite's eq. (3) series (`ballistic.CosSeries`).

    ``model``: None (the closed form at heights[0]) or a `full_model.FullModel`: the full model is
    integrated over its horizon at heights[0] and the osculating oscillation at its end
    (`full_model.handover`) starts the averaged descent; the outputs then add ``full_alpha_max``
    and ``full_beta_bar`` over the horizon.

    ``atmosphere`` may give each sample its own density: one whose ``density(H)`` maps H of shape
    (h, 1) to (h, n), e.g. `space_weather.DensityTable.at` (per-sample space weather).
    """
    H = heights[:, None]  # (h, 1): broadcasts against a per-sample atmosphere's (h, n)
    ballistic = ballistic_model(satellite, ballistic)
    extra = {}
    if model is None:
        osc0 = oscillation_at_separation(satellite, states, heights[0], atmosphere)
    else:
        traj, rb, _ = full_model.run(satellite, states, heights[0], atmosphere, ballistic, model)
        osc0 = full_model.handover(rb, traj.final)
        extra = {"full_alpha_max": traj.alpha_max, "full_beta_bar": traj.beta_bar}
    a = satellite.restoring_coefficient(H, atmosphere)
    osc, converged = descent.track(osc0, a, coupling, ballistic=ballistic, substeps=substeps, return_converged=True)
    alpha_max, beta, stabilized = osc.alpha_max, ballistic.mean(osc), osc.stabilized
    rate = 2.0 * beta * (dynamic_pressure(H, atmosphere) * circular_velocity(H) / gravity(H))
    inv = 1.0 / rate
    dH = -jnp.diff(heights)[:, None]
    t = jnp.concatenate([jnp.zeros_like(inv[:1]), jnp.cumsum(dH * _log_mean(inv[:-1], inv[1:]), axis=0)])
    return {"alpha_max": alpha_max.T, "beta_bar": beta.T, "time": t.T, "stabilized": stabilized.T,
            "converged": jnp.all(converged, axis=0), **extra}


# ------------------------------------------------------------------------ chunked driver
def _mesh():
    # Local devices only: on several hosts each process shards its own blocks (see `run_chunks`).
    devices = jax.local_devices()
    return jax.sharding.Mesh(np.array(devices), (AXIS,)) if len(devices) > 1 else None


MIN_BATCH = 1024
"""Smallest batch a closed-form block is compiled for (small studies share one compiled shape)."""


def _padded_size(n: int, multiple: int, minimum: int = MIN_BATCH) -> int:
    """Batch size compiled for n samples: the next of 2^k·(1, 1.25, 1.5, 1.75) (≥ ``minimum``,
    ≤ BLOCK), so a study compiles for at most a few shapes and pads by under 25 %, rounded up to a
    multiple of the device count."""
    _checks.check_count("n", n, 1, BLOCK)
    _checks.check_count("multiple", multiple, 1)
    octave = 1 << max(n - 1, 1).bit_length() - 1  # largest power of two below n
    size = next(octave * q // 4 for q in (4, 5, 6, 7, 8) if octave * q // 4 >= n)
    size = min(BLOCK, max(minimum, size))
    return -(-size // multiple) * multiple


def _pad(states, size):
    n = states.alpha0.shape[0]
    if size < n:
        raise ValueError(f"padded size {size} is smaller than the batch of {n} samples")
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], size - n, axis=0)]) if size > n else x, states)


def _progress(total: int, enabled: bool, desc: str):
    """A tqdm bar over ``total`` samples on stderr (disabled: a no-op bar)."""
    return tqdm(total=total, unit="sample", unit_scale=True, disable=not enabled, desc=desc, file=sys.stderr,
                dynamic_ncols=True, leave=True)


def _in_sub_blocks(run, states, args, size):
    """``run(states, args)`` evaluated on consecutive sub-blocks of ``size`` rows by a loop.

    Why: a block's model is some sixty kernels, each reading and writing arrays of the whole
    block; on cache-sized sub-blocks their intermediates stay in cache (as in
    `closed_form.separation_outputs`). The last sub-block's start is clamped to end at the
    batch's end: it overlaps its predecessor, whose rows it rewrites with the same values (every
    block function maps rows independently, and every sub-block has the same shape).
    """
    n = jax.tree.leaves(states)[0].shape[0]
    if n <= size:
        return run(states, args)
    rows = lambda start: jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, size), states)  # noqa: E731
    shapes = jax.eval_shape(lambda s: run(s, args), rows(0))

    def body(i, out):
        start = jnp.minimum(i * size, n - size)
        return jax.tree.map(lambda o, r: jax.lax.dynamic_update_slice_in_dim(o, r, start, 0), out, run(rows(start), args))

    init = jax.tree.map(lambda s: jnp.zeros((n,) + s.shape[1:], s.dtype), shapes)
    return jax.lax.fori_loop(0, -(-n // size), body, init)


@eqx.filter_jit
def _evaluate_block(fn, sampler, key, block, padded, size, args, draws, outputs=None, shard=False, reduce=None,
                    transfer=None, sub_block=None):
    # One program per block: the draws of block ``block`` (`sample_block`: BLOCK of them, so a
    # block's draws do not depend on n), their first ``padded`` rows, and ``fn`` on them. The
    # rows past the block's ``size`` are further draws of the same block, evaluated and left out
    # of every count; sampling inside the program lets XLA skip draws ``fn`` does not read (ψ0
    # in the closed form). ``fn`` is a module-level function (static, hashed by identity) and
    # ``args`` a pytree, so studies that differ only in array values (σ, satellite, altitude
    # grid) share one compilation; ``block`` and ``size`` are traced, so a study's blocks share it.
    # ``outputs`` (static): the names to compute; XLA then drops the work of the others.
    # ``shard``: each local device runs ``fn`` on its share of the block (every block function
    # maps samples independently). Returns (the ``transfer`` outputs (None: all), the number of
    # valid rows with a NaN in each floating output, ``reduce(outputs, valid)`` or None): a
    # study that streams its statistics by ``reduce`` moves only what it keeps off the device.
    # ``sub_block``: ``fn`` runs on sub-blocks of that many rows (`_in_sub_blocks`).
    states = _block_draws(sampler, key, block, padded, draws)
    # The draws are computed as their own fusion (`_xla_cpu.materialize`): fused into ``fn`` they
    # would be vectorized with its per-device shape, and their last bits (erfinv, sin/cos) would
    # depend on the device count.
    leaves, treedef = jax.tree.flatten(states)
    states = jax.tree.unflatten(treedef, materialize(*leaves))

    def run(states, args):
        out = fn(args[0], states, *args[1:])
        return out if outputs is None else {k: v for k, v in out.items() if k in outputs}

    if sub_block is not None:
        run = functools.partial(_in_sub_blocks, run, size=sub_block)
    out = split_batch(run, states, args) if shard else run(states, args)
    valid = jnp.arange(padded) < size
    nan = {k: jnp.sum(valid & jnp.isnan(v).reshape(padded, -1).any(axis=1))
           for k, v in out.items() if jnp.issubdtype(v.dtype, jnp.floating)}
    kept = out if transfer is None else {k: out[k] for k in transfer if k in out}
    return kept, nan, None if reduce is None else reduce(out, valid)


_reduce_loaded = eqx.filter_jit(lambda reduce, part: reduce(part, jnp.ones(jax.tree.leaves(part)[0].shape[:1], bool)))
"""``reduce`` of a block loaded from a checkpoint (all its rows valid)."""


MAX_SAMPLES = 100_000_000
"""Default upper bound on the samples of one study that keeps them (pass ``max_samples`` to go
past it): kept samples are held in memory, ~60 bytes each at separation and ~20 bytes per height
in descent. A study with ``keep=()`` holds one block at a time and has no bound."""


def _check_key(key) -> None:
    try:
        data = np.asarray(jax.random.key_data(key)) if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key) else np.asarray(key)
    except (TypeError, ValueError):
        data = None
    if data is None or data.dtype != np.uint32 or data.shape != (2,):
        raise ValueError(f"key must be one PRNG key (jax.random.PRNGKey(seed) or jax.random.key(seed)), got {key!r}")


def _check_n(n, max_samples) -> int:
    if max_samples is not None:
        _checks.check_count("max_samples", max_samples, 1)
    n = _checks.check_count("n", n, 1)
    if max_samples is not None and n > max_samples:
        raise ValueError(
            f"n = {n} exceeds max_samples = {max_samples}: the samples are held in memory; pass "
            "max_samples=... (CLI: --allow-huge) to go past it, or split the study with worker=(index, count)"
        )
    return n


def _memory_bytes() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def run_chunks(
    fn: Callable[..., dict],
    args: tuple,
    sampler: SeparationSampler | WithActivity,
    key: PRNGKeyArray,
    n: int,
    *,
    progress: bool = True,
    checkpoint_dir: str | Path | None = None,
    shard: bool = True,
    worker: tuple[int, int] | None = None,
    max_samples: int | None = MAX_SAMPLES,
    stamp: dict | None = None,
    discard_checkpoints: bool = False,
    on_block: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]] | None = None,
    outputs: tuple[str, ...] | None = None,
    min_batch: int = MIN_BATCH,
    reduce: Callable[[dict, jax.Array], Any] | None = None,
    keep: tuple[str, ...] | None = None,
    sub_block: int | None = None,
) -> dict[str, np.ndarray] | None:
    """Evaluate ``fn(args[0], states, *args[1:])`` block by block over n samples; concatenate.

    ``on_block``: called with each block's outputs (numpy, in block order), it returns the
    per-sample arrays to hold (default: all outputs), so a caller can stream statistics and keep
    only what it needs: memory is then one block plus the returned arrays. ``min_batch``: the
    smallest padded batch (the full model pads to its lanes instead: every padded trajectory is
    integrated). ``outputs``: the names
    of ``fn``'s outputs to compute (default all; ignored with a ``checkpoint_dir``, whose blocks
    always hold every output). ``reduce``: a function of (a block's outputs, which rows are
    valid) run inside the block's program (an `eqx.Module` or module-level function); its result,
    as numpy, is passed to ``on_block`` as ``on_block(part, reduced)``, and only the outputs named
    in ``keep`` (None: all) leave the device. ``sub_block``: ``fn`` runs on sub-blocks of that
    many samples inside a block's program (cache-sized; the values are the same).

    With ``checkpoint_dir`` each finished block is saved there (atomically, with a checksum) and
    reused on a rerun, so an interrupted study resumes to the identical result. The folder is
    stamped with everything that determines the numbers (``fn``, ``args``, the sampler, key, n,
    BLOCK, library versions and the caller's ``stamp``): a folder holding another study's blocks
    is refused with a ValueError (``discard_checkpoints=True`` deletes those blocks, and only
    them); a corrupt, mis-sized or foreign block is named in a `CheckpointWarning` and
    recomputed. With several local devices (and ``shard``) each block is split across them
    (`jax.shard_map`: each device runs ``fn`` on its share, so ``fn`` must map samples
    independently); outputs equal the single-device ones to rounding (XLA vectorizes the
    per-device shape differently; the descent's α_max by ≤ 1e-13 rad, the full model bitwise).

    ``n`` must be an int in [1, max_samples] (``max_samples=None``: no bound, but n must still fit
    in memory, which is checked after the first block). A NaN in any output is a ValueError: it
    comes from inputs outside the models' domain, never from a valid state.

    ``worker=(index, count)`` (e.g. ``(jax.process_index(), jax.process_count())`` after
    ``jax.distributed.initialize()``) computes only the blocks ``b % count == index`` into a
    shared ``checkpoint_dir`` and returns None (holding nothing in memory); a final call without
    ``worker`` on the same folder assembles the full result from the checkpoints.
    """
    _checks.require_x64("run_chunks")
    n = _check_n(n, max_samples)
    _check_key(key)
    if worker is not None:
        if not (isinstance(worker, tuple) and len(worker) == 2):
            raise ValueError(f"worker must be a tuple (index, count), got {worker!r}")
        index = _checks.check_count("worker index", worker[0], 0)
        count = _checks.check_count("worker count", worker[1], 1)
        if checkpoint_dir is None or index >= count:
            raise ValueError(f"worker=(index, count) needs 0 <= index < count and a checkpoint_dir, got {worker}")
    mesh = _mesh() if shard else None
    store = None
    if checkpoint_dir is not None:
        full_stamp = {
            "function": _io.fingerprint(fn),
            "args": _io.fingerprint(args),
            "sampler": _io.fingerprint(sampler),
            "key": np.asarray(jax.random.key_data(key) if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key) else key).tolist(),
            "n": n,
            "block": BLOCK,
            "versions": provenance.versions(provenance.NUMERIC_PACKAGES),
            "git_commit": provenance.git_commit(),
            "study": stamp or {},
        }
        store = _io.CheckpointStore(checkpoint_dir, full_stamp, discard=discard_checkpoints)
    out: dict[str, np.ndarray] | None = None
    resumed = 0
    n_blocks = math.ceil(n / BLOCK)
    with _progress(n, progress, "blocks" if worker is None else f"worker {worker[0]}/{worker[1]}") as bar:
        for block in range(n_blocks):
            if worker is not None and block % worker[1] != worker[0]:
                continue
            size = min(BLOCK, n - block * BLOCK)
            reduced = None
            part = store.load(block, size) if store is not None else None
            if part is not None:
                resumed += 1
            else:
                padded = _padded_size(size, 1 if mesh is None else mesh.devices.size, min_batch)
                wanted = None if outputs is None or store is not None else tuple(sorted(outputs))
                transfer = None if reduce is None or store is not None or keep is None else tuple(sorted(keep))
                part, nan, reduced = _evaluate_block(fn, sampler, key, jnp.asarray(block, jnp.uint32), padded,
                                                     jnp.asarray(size), args, BLOCK, wanted, mesh is not None, reduce,
                                                     transfer, sub_block)
                part = jax.tree.map(lambda x: np.asarray(x)[:size], part)
                for name, count in nan.items():
                    if int(count):
                        raise ValueError(
                            f"{fn.__name__}: output {name!r} is NaN for {int(count)} "
                            f"of the {size} samples of block {block}: an input (atmosphere, satellite, sampler) is "
                            "outside the models' domain"
                        )
                if store is not None:
                    store.save(block, size, part)
            if worker is None:
                if reduce is not None:
                    reduced = jax.tree.map(np.asarray, _reduce_loaded(reduce, part) if reduced is None else reduced)
                    part = {k: part[k] for k in (part if keep is None else keep) if k in part}
                if on_block is not None:
                    part = on_block(part) if reduce is None else on_block(part, reduced)
                if out is None:
                    need = sum(v[:1].nbytes for v in part.values()) * n
                    mem = _memory_bytes()
                    if mem is not None and need > 0.8 * mem:
                        raise ValueError(
                            f"n = {n} samples need {need / 1e9:.1f} GB of memory, more than 80 % of the "
                            f"{mem / 1e9:.1f} GB here: split the study with worker=(index, count) and a checkpoint_dir"
                        )
                    out = {k: np.empty((n,) + v.shape[1:], v.dtype) for k, v in part.items()}
                for k, v in part.items():
                    out[k][block * BLOCK : block * BLOCK + size] = v
            bar.update(size)
            if resumed:
                bar.set_postfix(resumed_blocks=resumed, refresh=False)
    if worker is not None:
        return None
    result = _Samples(out)
    result.resumed_blocks = resumed
    return result


# ----------------------------------------------------------------------------- studies
SAMPLE_UNITS = {
    "alpha_max": "rad",
    "alpha_min": "rad",
    "beta_bar": "m^2/kg",
    "period": "s",
    "R": "rad/s",
    "G": "rad/s",
    "stabilized": "bool",
    "converged": "bool",
    "time": "s",
    "heights": "m",
    "lifetime": "s",
}
"""Units of the sample arrays of the studies (saved as the ``units`` entry of samples.npz)."""


_ROOTS_CRITERION = ("a root of the energy cubic off by more than closed_form.roots.ROOT_RESIDUAL rounding errors "
                    "of the cubic (backward error)")

OUTPUT_NAMES = ("alpha_max", "alpha_min", "beta_bar", "period", "R", "G", "stabilized", "time", "lifetime",
                "converged")
"""Per-sample outputs of the closed-form studies (separation: all but time and lifetime;
descent: alpha_max, beta_bar, time, stabilized, lifetime, converged), for ``keep``."""


class _Samples(dict):
    """The samples of `run_chunks`, which also says how many blocks came from checkpoints."""

    resumed_blocks: int = 0


@dataclasses.dataclass
class StudyResult:
    """Samples (numpy arrays, SI units/radians: see ``units``), their summary statistics and provenance.

    ``units`` maps each sample key to its unit (`SAMPLE_UNITS` by default); ``provenance``
    gets ``resumed_blocks``, the number of blocks read back from checkpoints.
    """

    samples: dict[str, np.ndarray]
    summary: dict
    provenance: dict
    units: dict[str, str] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self.units = {k: self.units.get(k, SAMPLE_UNITS.get(k, "unspecified")) for k in self.samples}
        self.provenance.setdefault("resumed_blocks", getattr(self.samples, "resumed_blocks", 0))

    def save(self, directory: str | Path, force: bool = False) -> Path:
        """Write ``samples.npz`` (with a ``units`` entry: JSON {key: unit}) and then ``summary.json``
        (summary + provenance: the commit marker), each atomically.

        Refuses (FileExistsError) to overwrite a saved result, or any file of those names that
        nanosat_jax did not write, unless ``force``."""
        folder = _io.OutputFolder(directory, ["summary.json", "samples.npz"], force, what="results folder")
        units = {k: self.units.get(k, SAMPLE_UNITS.get(k, "unspecified")) for k in self.samples}
        folder.savez("samples.npz", {**self.samples, "units": np.asarray(json.dumps(units))})
        folder.write_json("summary.json", {"summary": self.summary, "provenance": self.provenance, "units": units})
        return folder.path


def _check_study_inputs(where, satellite, sampler, key, n, atmosphere, ballistic, max_samples, heights) -> int:
    """The checks every study makes before computing (x64, types, n, orbital altitudes in the
    atmosphere's range)."""
    from .satellite import Satellite

    _checks.require_x64(where)
    if not isinstance(satellite, Satellite):
        raise ValueError(f"{where}: satellite must be a Satellite, got {type(satellite).__name__}")
    if not (hasattr(sampler, "sample") and hasattr(sampler, "describe")):
        raise ValueError(f"{where}: sampler must be a SeparationSampler, got {type(sampler).__name__}")
    _checks.check_float64(f"{where}: satellite", satellite)
    _checks.check_float64(f"{where}: sampler", sampler)
    check_model(ballistic, f"{where}: ballistic")
    _check_key(key)
    n = _check_n(n, max_samples)
    for name, h in heights.items():
        _checks.check_altitude(f"{where}: {name}", h, atmosphere)
    return n


MODELS = ("closed_form", "full")
"""The models a study can run: the article's closed form, or the rigid body on its orbit."""


def _full_model_of(model, orbits) -> "full_model.FullModel | None":
    """None for the closed form, else the `full_model.FullModel` that ``model`` names or is."""
    if isinstance(model, full_model.FullModel):
        return model
    _checks.check_choice("model", model, MODELS)
    return None if model == "closed_form" else full_model.FullModel(orbits=orbits)


def _min_batch(full) -> int:
    """Smallest padded batch: MIN_BATCH for the closed form; for the full model, whose padded
    trajectories are all integrated, its blocks of lanes on every device."""
    return MIN_BATCH if full is None else full_model.LANES * jax.device_count()


def _validity(satellite, H, atmosphere, full) -> dict:
    """|a|/n² at H and, for the closed form below `validity.MIN_RATIO`, a warning (also on stderr)."""
    record = {"abs_a_over_n2": validity.ratio(satellite, H, atmosphere), "min_ratio_closed_form": validity.MIN_RATIO}
    message = None if full is not None else validity.closed_form_warning(satellite, H, atmosphere)
    if message is not None:
        warnings.warn(message, stacklevel=3)
        record["warning"] = message
    return record


ALPHA_GRID = statistics.HistogramGrid.linear(0.0, 180.0, 0.01, "deg")
"""Histogram grid of the streamed α_max percentiles: 0.01° bins on [0°, 180°]."""

TIME_GRID = statistics.HistogramGrid.log(1.0, 1e12, 1.0 + 1e-4, "s")
"""Histogram grid of the streamed times to height: [0, 1 s), then bins of relative width 10⁻⁴ up
to 10¹² s (3·10⁴ years)."""

BETA_BINS = 20_000
"""Bins of the streamed β̄ histogram, on the range of β(α) over α ∈ [0, π] (`beta_grid`)."""


def beta_grid(satellite: Satellite, ballistic: BallisticModel | None = None) -> statistics.HistogramGrid:
    """Histogram grid of the streamed β̄ percentiles (m²/kg): `BETA_BINS` bins on the range of
    β(α), α ∈ [0, π] (by 20 001 points, widened by 1 % of the span), which holds every average of
    β over a motion. ``ballistic``: the β model (None: the satellite's eq. (3) series)."""
    alpha = np.linspace(0.0, np.pi, 20_001)
    ballistic = ballistic_model(satellite, ballistic)
    if isinstance(ballistic, CosSeries):  # on the host, in numpy
        beta = np.polynomial.polynomial.polyval(np.cos(alpha), np.asarray(ballistic.coeffs))
    else:
        beta = np.asarray(jax.jit(jax.vmap(ballistic))(jnp.asarray(alpha)))
    lo, hi = float(np.min(beta)), float(np.max(beta))
    pad = max(0.01 * (hi - lo), 1e-9 * max(abs(lo), abs(hi)), 1e-300)
    return statistics.HistogramGrid.linear(lo - pad, hi + pad, (hi - lo + 2 * pad) / BETA_BINS, "m^2/kg")


def _check_keep(where: str, keep) -> tuple[str, ...] | None:
    if keep is None:
        return None
    if isinstance(keep, str) or not all(isinstance(k, str) for k in keep) or len(set(keep)) != len(tuple(keep)):
        raise ValueError(f"{where}: keep must be None (all outputs) or a tuple of distinct output names, got {keep!r}")
    return tuple(keep)


class _SeparationStatistics(eqx.Module):
    """A separation block's streamed statistics, computed inside its program (`run_chunks`'
    ``reduce``): `statistics.block_statistics` of α_max (deg) and β̄, and the counts of the
    summary. Only valid rows count."""

    alpha_grid: statistics.HistogramGrid = eqx.field(static=True)
    beta_grid: statistics.HistogramGrid = eqx.field(static=True)
    limits: Float[Array, " k"] = eqx.field(converter=jnp.asarray)  # rad

    def __call__(self, out: dict, valid: jax.Array) -> dict:
        return {
            "alpha_max": statistics.block_statistics(jnp.rad2deg(out["alpha_max"]), valid, self.alpha_grid),
            "beta_bar": statistics.block_statistics(out["beta_bar"], valid, self.beta_grid),
            "not_stabilized": jnp.sum(valid & ~out["stabilized"]),
            "above": jnp.sum(valid[:, None] & (out["alpha_max"][:, None] > self.limits), axis=0),
            "unconverged": jnp.sum(valid & ~out["converged"]),
        }


def _check_keep_names(where: str, keep, fn, args, sampler, key, host=()) -> None:
    """Refuse names in ``keep`` that are not outputs of ``fn`` (or computed on the host: ``host``)
    before any block is compiled: the names come from ``fn``'s abstract evaluation on one draw
    (a trace), since they depend on the model and the sampler."""
    if not keep:
        return
    names = set(eqx.filter_eval_shape(lambda k: fn(args[0], sampler.sample(k, 1), *args[1:]), key)) | set(host)
    unknown = sorted(set(keep) - names)
    if unknown:
        raise ValueError(f"{where}: keep names {unknown}, which are not outputs of this study "
                         f"(its outputs: {', '.join(sorted(names))})")


class _Keep:
    """``on_block`` of a study: streams the block into ``stream(part)`` and returns the kept
    outputs (all for ``keep=None``; the names are checked by `_check_keep_names`)."""

    def __init__(self, keep, stream):
        self.keep, self.stream = keep, stream

    def __call__(self, part, *reduced):
        part = self.stream(part, *reduced)
        return part if self.keep is None else {k: part[k] for k in self.keep}


def _with_unit(summary: dict, unit: str) -> dict:
    return {**summary, "unit": unit}


def separation_study(
    satellite: Satellite,
    sampler: SeparationSampler,
    key: PRNGKeyArray,
    n: int = 10_000,
    *,
    H: float = 380e3,
    atmosphere: Atmosphere | None = None,
    ballistic: BallisticModel | None = None,
    progress: bool = True,
    checkpoint_dir: str | Path | None = None,
    alpha_limits_deg: Sequence[float] = (30.0, 60.0, 90.0, 150.0),
    worker: tuple[int, int] | None = None,
    max_samples: int | None = MAX_SAMPLES,
    model: "str | full_model.FullModel" = "closed_form",
    orbits: float = 10.0,
    keep: tuple[str, ...] | None = None,
) -> StudyResult | None:
    """α_max and β̄ of n random separations at altitude H (m).

    Args:
        satellite: a `Satellite`. sampler: a `SeparationSampler`. key: PRNG key. n: samples.
        H: altitude, m. atmosphere: default `USSA76()`.
        ballistic: the β(α) model (`ballistic.BallisticModel`), e.g. ``ExactBallistic(fn)`` for
            an exact roll-averaged β(α) (m²/kg, α in rad) averaged by quadrature; default (None):
            eq. (6) on ``satellite.ballistic_coeffs`` (`ballistic.CosSeries`).
        alpha_limits_deg: thresholds of the reported P(α_max > limit).
        worker: (index, count) to compute only this worker's share of the blocks into
            ``checkpoint_dir`` (multi-host runs; returns None) — see `run_chunks`.
        model: "closed_form" (the article's model, eqs. 4–6), "full" (the rigid body with the flow
            turning at n(H) and gravity gradient, `full_model`, over ``orbits`` orbital periods)
            or a `full_model.FullModel` with its own options.
        keep: the per-sample outputs to return in ``samples`` (None: all; ``()``: none, and then
            memory is one block whatever n, and ``max_samples`` does not apply).

    Summary: statistics of α_max (deg) and β̄ (m²/kg), P(α_max > limit), the fraction not
    stabilized (α reaches 180°; for the full model, of the osculating oscillation at the end of the
    horizon) and ``validity``: |a|/n² at H, with a warning where the closed form is run below
    `validity.MIN_RATIO`. Under the full model α_max is the maximum over the horizon and β̄ the time
    average over it. Each block's statistics are computed inside its program
    (`statistics.block_statistics`) and merged over the blocks (`statistics.StreamingSummary`):
    moments, min/max and probabilities exact; percentiles exact for kept outputs, otherwise from
    histograms on `ALPHA_GRID` and `beta_grid` (within half a bin); each summary's ``method`` says
    which. α reaches 180° only over the top in a plane or where G = −R: for rates drawn in three
    dimensions a set of measure zero, so the fraction not stabilized is 0 even where α_max comes
    within a degree of 180°; P(α_max > limit) measures how far from the flow the draws swing.
    """
    atmosphere = USSA76() if atmosphere is None else atmosphere
    keep = _check_keep("separation_study", keep)
    if keep == ():
        max_samples = None
    n = _check_study_inputs("separation_study", satellite, sampler, key, n, atmosphere, ballistic, max_samples, {"H": H})
    for x in alpha_limits_deg:
        _checks.check_real("separation_study: alpha_limits_deg", x, 0.0, 180.0, lo_open=True, hi_open=True, unit="deg")
    full = _full_model_of(model, orbits)
    args = (satellite, jnp.asarray(H, jnp.float64), atmosphere, ballistic)
    fn = separation_outputs if full is None else full_model.separation_outputs
    if full is not None:
        args = args + (full,)
    valid = _validity(satellite, H, atmosphere, full)
    alpha = statistics.StreamingSummary(ALPHA_GRID)
    beta = statistics.StreamingSummary(beta_grid(satellite, ballistic))
    limits = np.deg2rad(np.asarray(alpha_limits_deg, dtype=np.float64))
    counts = {"not_stabilized": 0, "above": np.zeros(limits.size, np.int64), "unconverged": 0}

    def stream(part, reduced):
        alpha.merge(reduced["alpha_max"])
        beta.merge(reduced["beta_bar"])
        counts["above"] += reduced["above"]
        counts["not_stabilized"] += int(reduced["not_stabilized"])
        counts["unconverged"] += int(reduced["unconverged"])
        return part

    _check_keep_names("separation_study", keep, fn, args, sampler, key)
    needed = None if keep is None else ("alpha_max", "beta_bar", "stabilized", "converged", *keep)
    samples = run_chunks(fn, args, sampler, key, n, progress=progress, checkpoint_dir=checkpoint_dir,
                         worker=worker, max_samples=max_samples, on_block=_Keep(keep, stream), outputs=needed,
                         min_batch=_min_batch(full), reduce=_SeparationStatistics(alpha.grid, beta.grid, limits), keep=keep,
                         sub_block=SEPARATION_BLOCK if full is None else None)
    if samples is None:
        return None
    kept = lambda name: samples.get(name)  # noqa: E731
    summary = {
        "alpha_max": _with_unit(alpha.summary(exact=None if kept("alpha_max") is None else np.rad2deg(kept("alpha_max"))), "deg"),
        "beta_bar": _with_unit(beta.summary(exact=kept("beta_bar")), "m^2/kg"),
        "fraction_not_stabilized": counts["not_stabilized"] / n,
        "probability_alpha_max_above_deg": {str(x): int(c) / n for x, c in zip(alpha_limits_deg, counts["above"])},
        "validity": valid,
        "solver": {"unconverged_samples": counts["unconverged"], "criterion": _ROOTS_CRITERION},
    }
    if counts["unconverged"]:
        warnings.warn(f"separation_study: the roots of the energy cubic did not converge for {counts['unconverged']} "
                      f"of {n} samples (samples['converged'] marks them)", stacklevel=2)
    prov = provenance.record(
        study="separation", n=n, key=np.asarray(jax.random.key_data(key)).tolist(), altitude_m=H,
        satellite=satellite.describe(), sampler=sampler.describe(), atmosphere=atmosphere.describe(),
        beta=ballistic_model(satellite, ballistic).describe(),
        block=BLOCK, model="closed_form" if full is None else full.describe(),
        kept_samples="all" if keep is None else list(keep),
    )
    return StudyResult(samples, summary, prov)


def descent_study(
    satellite: Satellite,
    sampler: SeparationSampler,
    key: PRNGKeyArray,
    n: int = 10_000,
    *,
    H0: float = 380e3,
    H_end: float = 150e3,
    dH: float = 2e3,
    report_heights: Sequence[float] = (380e3, 330e3, 280e3, 230e3),
    atmosphere: Atmosphere | None = None,
    ballistic: BallisticModel | None = None,
    progress: bool = True,
    checkpoint_dir: str | Path | None = None,
    substeps: int = 1,
    coupling: str = "drag",
    worker: tuple[int, int] | None = None,
    max_samples: int | None = MAX_SAMPLES,
    solar_activity: SolarActivity | None = None,
    model: "str | full_model.FullModel" = "closed_form",
    orbits: float = 10.0,
    keep: tuple[str, ...] | None = None,
) -> StudyResult | None:
    """α_max(H), β̄(H), time to each height and orbital lifetime down to H_end, for n samples.

    ``coupling``: "drag" (default) follows the action with its first-order drift due to the
    phase-dependent descent rate; "article" holds J fixed as the article does (see
    `descent_outputs`). ``substeps``: RK4 steps per grid interval of the drift equation.
    ``ballistic``, ``worker``: as in `separation_study`.

    ``model``: "closed_form" starts the descent from the article's oscillation at H0; "full" (or a
    `full_model.FullModel`) integrates the full model over ``orbits`` orbital periods at H0 and
    hands the osculating constants (R, G, E of the final state, rates relative to the orbital
    frame) to the averaged descent; the samples then add ``full_alpha_max`` and ``full_beta_bar``
    over that horizon, and the provenance says so. The descent during the horizon is neglected.

    Altitudes in m on the grid H0, H0 − dH, …, H_end (H_end must lie on it, as must every
    report height). Samples: ``alpha_max``, ``beta_bar``, ``time`` of shape (n, len(grid)) and
    the grid ``heights``; ``lifetime`` = time to H_end, s. ``keep``: the per-sample outputs to
    return (None: all, with ``lifetime``; ``()``: none, memory one block whatever n). The summary
    is streamed as in `separation_study` (times on `TIME_GRID`).

    ``solar_activity``: a `space_weather.SolarActivity` law; each sample then draws its own
    (F10.7, F10.7a, Ap) (samples ``f107``, ``f107a``, ``ap``) and descends through its own NRLMSIS
    density, tabulated once over [H_end, H0] at the date and location of ``atmosphere`` (an
    ``NRLMSIS``, whose own indices are unused; `space_weather.DensityTable`). The draws use a
    key stream apart from the separation states', which stay those of the study without it.
    """
    atmosphere = USSA76() if atmosphere is None else atmosphere
    keep = _check_keep("descent_study", keep)
    if keep == ():
        max_samples = None
    n = _check_study_inputs("descent_study", satellite, sampler, key, n, atmosphere, ballistic, max_samples,
                            {"H0": H0, "H_end": H_end, **{f"report height {h!r}": h for h in report_heights}})
    _checks.check_real("descent_study: dH", dH, 0.0, lo_open=True, unit="m")
    descent._check_coupling(coupling)
    _checks.check_count("descent_study: substeps", substeps, 1)
    steps = (H0 - H_end) / dH
    if not (H0 > H_end and dH > 0 and abs(steps - round(steps)) < 1e-9):
        raise ValueError(f"need H0 > H_end and (H0 − H_end)/dH an integer, got H0={H0}, H_end={H_end}, dH={dH}")
    heights = H0 - dH * np.arange(round(steps) + 1)
    index = {}
    for h in report_heights:
        i = np.flatnonzero(np.isclose(heights, h, rtol=0, atol=1e-6))
        if i.size == 0:
            raise ValueError(f"report height {h} m is not on the grid {H0}…{H_end} step {dH}")
        index[h] = int(i[0])
    grid = jnp.asarray(heights)
    fn, run_sampler, run_atmosphere = descent_outputs, sampler, atmosphere
    if solar_activity is not None:
        from . import space_weather

        fn, run_sampler, run_atmosphere = space_weather.descent_inputs(solar_activity, sampler, atmosphere, H_end, H0)
    full = _full_model_of(model, orbits)
    valid = _validity(satellite, H0, atmosphere, full)
    if solar_activity is not None:
        valid["atmosphere"] = "the template atmosphere's own indices (solar activity is drawn per sample)"
    args = (satellite, grid, run_atmosphere, ballistic, substeps, coupling) + (() if full is None else (full,))
    b_grid = beta_grid(satellite, ballistic)
    streams = {i: (statistics.StreamingSummary(ALPHA_GRID), statistics.StreamingSummary(b_grid),
                   statistics.StreamingSummary(TIME_GRID)) for i in set(index.values())}
    lifetime = statistics.StreamingSummary(TIME_GRID)
    beta_by_height = statistics.StreamingSummary(shape=heights.shape)
    counts = {"unconverged": 0}

    def stream(part):
        counts["unconverged"] += int(np.count_nonzero(~part["converged"]))
        for i, (a, b, t) in streams.items():
            a.add(np.rad2deg(part["alpha_max"][:, i]))
            b.add(part["beta_bar"][:, i])
            t.add(part["time"][:, i])
        beta_by_height.add(part["beta_bar"])
        part["lifetime"] = part["time"][:, -1]
        lifetime.add(part["lifetime"])
        return part

    _check_keep_names("descent_study", keep, fn, args, run_sampler, key, host=("lifetime",))
    needed = None if keep is None else ("alpha_max", "beta_bar", "time", "converged", *keep)
    samples = run_chunks(fn, args, run_sampler, key, n, progress=progress, checkpoint_dir=checkpoint_dir,
                         worker=worker, max_samples=max_samples,
                         on_block=_Keep(keep, stream), outputs=needed,
                         min_batch=_min_batch(full))
    if samples is None:
        return None
    samples["heights"] = heights
    column = lambda name, i: None if name not in samples else samples[name][:, i]  # noqa: E731
    at = {}
    for h, i in index.items():
        a, b, t = streams[i]
        alpha_exact = column("alpha_max", i)
        at[f"{h / 1e3:g}km"] = {
            "alpha_max": _with_unit(a.summary(exact=None if alpha_exact is None else np.rad2deg(alpha_exact)), "deg"),
            "beta_bar": _with_unit(b.summary(exact=column("beta_bar", i)), "m^2/kg"),
            "time_to_height": _with_unit(t.summary(exact=column("time", i)), "s"),
        }
    life_exact = samples.get("lifetime", column("time", -1))
    summary = {
        "at_height": at,
        "mean_beta_bar_vs_height": {"heights_m": heights.tolist(), "mean": beta_by_height.mean.tolist(),
                                    "method": "exact: block means merged (Chan et al. 1979)"},
        "lifetime_to_H_end": {**lifetime.summary(exact=life_exact), "unit": "s", "H_end_m": H_end},
        "validity": valid,
        "solver": {"unconverged_samples": counts["unconverged"],
                   "criterion": f"{_ROOTS_CRITERION} at separation, or a constant-action solve's last Newton step "
                                f"above {descent.CONVERGED_XTOL:g} rad after its trips (descent.alpha_max_path)"},
    }
    if counts["unconverged"]:
        message = (f"descent_study: the roots at separation or the constant-action solve did not converge for "
                   f"{counts['unconverged']} of {n} samples "
                   "(their α_max are the last iterates; samples['converged'] marks them)")
        warnings.warn(message, stacklevel=2)
    prov = provenance.record(
        study="descent", n=n, key=np.asarray(jax.random.key_data(key)).tolist(), H0_m=H0, H_end_m=H_end, dH_m=dH,
        satellite=satellite.describe(), sampler=sampler.describe(), atmosphere=run_atmosphere.describe(),
        beta=ballistic_model(satellite, ballistic).describe(),
        substeps=substeps, coupling=coupling, block=BLOCK,
        model="closed_form" if full is None else {
            **full.describe(), "handover": "osculating R, G, E at the end of the horizon (rates relative to the orbital frame)"},
        **({} if solar_activity is None else {"solar_activity": solar_activity.describe()}),
        kept_samples="all" if keep is None else list(keep),
    )
    return StudyResult(samples, summary, prov)
