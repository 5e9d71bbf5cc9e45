"""The closed form gives the same numbers with and without the XLA:CPU workarounds (`_xla_cpu`).

Each setting runs in its own process (the switch is read at import): the vectorizable sine,
cosine and arctangent, and the fusion barrier, against plain jnp and no barrier. The states
include the hard corners: tiny amplitudes, planar G = R, α near 180°, near-separatrix swings.
"""

import os
import subprocess
import sys
import textwrap

import numpy as np

SCRIPT = textwrap.dedent(
    """
    import sys, numpy as np, jax, jax.numpy as jnp
    import nanosat_jax as nj
    from nanosat_jax import _xla_cpu, descent
    assert _xla_cpu.ENABLED == (sys.argv[2] == "1")
    rng = np.random.default_rng(7)
    n = 4000
    al = rng.uniform(0, np.pi, n); ad = rng.normal(0, 0.01, n); wp = rng.normal(0, 0.01, n)
    R = rng.normal(0, 0.01, n) * (rng.uniform(size=n) < 0.7); a = -10 ** rng.uniform(-6, -3, n)
    k = n // 8  # corners: tiny amplitude, planar (ω⊥ = ωx = 0), near 180°, near the separatrix
    ad[:k] *= 1e-6; wp[:k] *= 1e-6
    R[k:2 * k] = 0.0; wp[k:2 * k] = 0.0
    al[2 * k:3 * k] = np.pi - 10 ** rng.uniform(-8, -2, k)
    ad[3 * k:4 * k] = np.sqrt(-2 * a[3 * k:4 * k] * (1 + np.cos(al[3 * k:4 * k]))) * (1 - 10 ** rng.uniform(-9, -3, k))
    wp[3 * k:4 * k] = 0.0; R[3 * k:4 * k] = 0.0
    coeffs = jnp.asarray([1.0, 0.3, -0.2, 0.1, 0.05, -0.02, 0.01])

    def outputs(al, ad, wp, R, a):
        o = nj.Oscillation.from_initial_state(al, ad, wp, R, a)
        return dict(alpha_max=o.alpha_max, alpha_min=o.alpha_min, beta=o.mean_ballistic_coefficient(coeffs),
                    action=o.action(), period=o.period, mean_cos=o.mean_value(jnp.cos),
                    cos_t=o.cos_alpha(37.0), adiabatic=descent.at_altitude(o, 3.0 * a, n_iter=40).alpha_max,
                    eq8=descent.alpha_max_eq8(o.alpha_max, a, 3.0 * a, variant="exact"))

    x = [jnp.asarray(v) for v in (al, ad, wp, R, a)]
    out = {k: np.asarray(v) for k, v in jax.jit(outputs)(*x).items()}
    if sys.argv[2] == "0":  # without the workarounds: the comparison reads the condition of the other run
        np.savez(sys.argv[1], **out)
        sys.exit()
    # Condition: the change of each output under a relative perturbation ε of each input,
    # Σ_i |∂out/∂x_i x_i| (forward mode), so that the comparison allows what rounding of the
    # inputs alone would move.
    cond = {k: np.zeros_like(v) for k, v in out.items()}
    tangent = jax.jit(lambda x, t: jax.jvp(outputs, tuple(x), tuple(t))[1])  # one compilation
    for i in range(5):
        d = tangent(x, [v if j == i else jnp.zeros_like(v) for j, v in enumerate(x)])
        for k in cond:
            cond[k] += np.abs(np.asarray(d[k]))
    np.savez(sys.argv[1], **out, **{"cond_" + k: v for k, v in cond.items()})
    """
)


def _run(path, enabled):
    env = dict(os.environ, NANOSAT_JAX_XLA_CPU=enabled)
    subprocess.run([sys.executable, "-c", SCRIPT, str(path), enabled], check=True, env=env, timeout=900)
    return np.load(path)


def test_closed_form_independent_of_the_xla_cpu_workarounds(tmp_path):
    # The allowance uses the condition computed with the workarounds on; the run without them
    # skips its own (compiling the forward derivative is most of a run's time).
    on, off = _run(tmp_path / "on.npz", "1"), _run(tmp_path / "off.npz", "0")
    assert not any(n.startswith("cond_") for n in off.files)
    for name in (n for n in on.files if not n.startswith("cond_")):
        x, y = on[name], off[name]
        assert np.array_equal(np.isfinite(x), np.isfinite(y)), name
        fin = np.isfinite(x)
        # 1e-12 (relative to max(1, |value|)), or what 64 ulps of rounding in the inputs move
        # (the near-separatrix swings, where the output is that sensitive to its inputs)
        cond = np.nan_to_num(on["cond_" + name][fin], posinf=np.inf)
        allowed = np.maximum(1e-12 * np.maximum(1.0, np.abs(y[fin])), 64 * np.finfo(float).eps * cond)
        bad = np.abs(x[fin] - y[fin]) > allowed
        assert not bad.any(), (name, np.flatnonzero(bad)[:5], (x[fin] - y[fin])[bad][:5])


def test_erf_inv_and_normal_are_xla_bit_for_bit():
    """`_xla_cpu.erf_inv` is ``lax.erf_inv`` and `_xla_cpu.normal` is `jax.random.normal`, bit for
    bit: on the central branch, on both tail branches (arrays made mostly of tail values, so that
    the gathered rows take several trips), at the bounds, and on draws of many keys and shapes."""
    import jax
    import jax.numpy as jnp

    import nanosat_jax  # noqa: F401  (float64)
    from nanosat_jax import _xla_cpu

    def same(x, y):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype == np.float64
        np.testing.assert_array_equal(x.view(np.int64), y.view(np.int64))

    rng = np.random.default_rng(3)
    lo = np.nextafter(-1.0, 0.0)
    edge = np.sqrt(-np.expm1(-np.array([6.25, 16.0])))  # |x| where w = −ln(1 − x²) changes branch
    cases = [
        rng.uniform(lo, 1.0, 100_003),
        np.concatenate([edge[:, None] + np.arange(-40, 41) * 2e-16 for _ in (0, 1)]).ravel() * np.repeat([1, -1], 162),
        rng.choice([1.0, -1.0], 5000) * -np.expm1(-rng.uniform(0, 37, 5000)),  # tails: most rows need the gather
        np.array([0.0, -0.0, lo, -lo, 1.0, -1.0, 1e-300, -1e-300, 0.5, np.nextafter(1.0, 0.0)]),
    ]
    erf_inv = jax.jit(_xla_cpu.erf_inv)
    for x in cases:
        x = jnp.asarray(x)
        same(erf_inv(x), jax.jit(jax.lax.erf_inv)(x))
        same(_xla_cpu.erf_inv(x), jax.lax.erf_inv(x))  # called outside jit
    same(erf_inv(jnp.asarray(cases[2]).reshape(50, 100)), jax.lax.erf_inv(jnp.asarray(cases[2]).reshape(50, 100)))
    assert np.isnan(np.asarray(erf_inv(jnp.array([np.nan, 0.1]))))[0]
    for seed, shape in enumerate([(1,), (3,), (2, 3), (7, 1), (1000, 3), (65_536, 3), (100_001,)]):
        for key in (jax.random.PRNGKey(seed), jax.random.key(seed + 100)):
            same(jax.jit(_xla_cpu.normal, static_argnums=1)(key, shape), jax.random.normal(key, shape))
            same(_xla_cpu.normal(key, shape), jax.random.normal(key, shape))  # called outside jit


def test_first_true_is_nonzero():
    """`_xla_cpu.first_true(mask, k)` gives ``jnp.nonzero(mask, size=k, fill_value=0)[0]``: the
    first k True indices in order, then 0s, for empty, sparse, dense and full masks."""
    import jax
    import jax.numpy as jnp

    from nanosat_jax import _xla_cpu

    rng = np.random.default_rng(5)
    first_true = jax.jit(_xla_cpu.first_true, static_argnums=1)
    for n in (1, 7, 1024, 10_240):
        for p in (0.0, 0.01, 0.3, 1.0):
            mask = jnp.asarray(rng.random(n) < p)
            for k in sorted({1, max(1, n // 8), n}):
                np.testing.assert_array_equal(first_true(mask, k), jnp.nonzero(mask, size=k, fill_value=0)[0])
