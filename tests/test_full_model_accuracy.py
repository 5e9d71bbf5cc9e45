"""Accuracy of `full_model.integrate` against an independent adaptive reference.

The reference is diffrax's adaptive Dopri8 at rtol 1e-12 (`integrate.simulate_rigid_body`) saved on
a dense grid: the extremes of cos α = e_Vx are the sampled extremes refined by the parabola through
the sample and its neighbours, β̄ is Simpson's rule on the grid (scipy). With ω h ≲ 3e-3 rad per grid
interval both errors are ≲ 1e-11, far below what is asserted. Four trajectories at 320 km with the
orbit's rotation and gravity gradient: a small oscillation, a wide one, a fast tumbler (~1°/s) and
an asymmetric body (δ = 0.2), over 3000 s (short enough that none is chaotic).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import simpson

import nanosat_jax as nj
from nanosat_jax import full_model, integrate, presets
from nanosat_jax.rigid_body import RigidBodyModel, absolute_rates, initial_state

H = 320e3
T1 = 3000.0
GRID = 20001
OMEGA_REL = np.array([[5e-4, 1e-3, -8e-4], [1e-3, 3e-3, 2e-3], [2e-3, 1.5e-2, -1e-2], [1e-3, 2e-3, 3e-3]])
ALPHA0 = np.array([0.3, 1.0, 0.5, 0.8])
PHI0 = np.array([0.4, 2.0, 4.0, 1.0])
PSI0 = np.array([1.0, 3.0, 0.2, 5.0])
DELTA = np.array([0.0, 0.0, 0.0, 0.2])


@pytest.fixture(scope="module")
def case():
    sat, atm = presets.samsat_qb50_like(), nj.USSA76()
    base = full_model.FullModel().rigid_body(sat, H, atm)
    n = base.orbital_rate
    model = RigidBodyModel(
        a=jnp.full(4, base.a), inertia_ratio=jnp.full(4, base.inertia_ratio), orbital_rate=jnp.full(4, n),
        gravity_gradient=True, asymmetry=jnp.asarray(DELTA), moment_scale=jnp.ones(4),
    )
    omega, e_V, e_R = jax.vmap(initial_state)(jnp.asarray(OMEGA_REL), ALPHA0, PHI0, PSI0)
    y0 = (absolute_rates(omega, e_V, e_R, jnp.full(4, n)), e_V, e_R)
    coeffs = np.asarray(sat.ballistic_coeffs)
    beta = lambda e_Vx: sum(c * e_Vx**k for k, c in enumerate(coeffs))  # noqa: E731

    ts = np.linspace(0.0, T1, GRID)
    _, v, _ = integrate.simulate_rigid_body(model, *y0, T1, save=integrate.SaveSeries(jnp.asarray(ts)), rtol=1e-12, atol=1e-14)
    c = np.asarray(v[..., 0])  # (4, GRID)

    def refined(row, k):
        if k == 0 or k == row.size - 1:
            return row[k]
        ym, y0_, yp = row[k - 1], row[k], row[k + 1]
        return y0_ - 0.125 * (yp - ym) ** 2 / (yp - 2.0 * y0_ + ym)

    ref = {
        "alpha_max": np.arccos([refined(row, int(np.argmin(row))) for row in c]),
        "alpha_min": np.arccos(np.clip([refined(row, int(np.argmax(row))) for row in c], -1, 1)),
        "beta_bar": simpson(beta(c), x=ts, axis=-1) / T1,
    }

    @jax.jit
    def run(model, y0, step):
        return jax.vmap(lambda m, y: full_model.integrate(m, y, T1, lambda e: beta(e[0]), step))(model, y0)

    return model, y0, run, ref


def _errors(out, ref):
    return {k: np.abs(np.asarray(getattr(out, k)) - ref[k]) for k in ref}


def test_default_step_matches_reference(case):
    model, y0, run, ref = case
    out = run(model, y0, full_model.DEFAULT_STEP)
    err = _errors(out, ref)
    assert np.all(err["alpha_max"] < 1e-7), err
    assert np.all(err["alpha_min"] < 1e-7), err
    assert np.all(err["beta_bar"] < 1e-9 * ref["beta_bar"]), err
    # the tumbler turns through large angles: its α_max is near π, its α_min near 0
    assert ref["alpha_max"][2] > 2.5 and np.all(np.asarray(out.steps) > 10)


def test_error_falls_at_high_order(case):
    """Halving the step divides the final-state error by ~2⁸ (Dopri8) and the α-extreme error by
    at least 2⁶ (the septic Hermite interpolant errs like step⁸, the RK like step⁸)."""
    model, y0, run, ref = case
    coarse, fine = run(model, y0, 1.0), run(model, y0, 0.5)
    finest = run(model, y0, 0.125)
    state = lambda o: np.concatenate([np.asarray(x) for x in o.final], -1)  # noqa: E731
    e_coarse = np.abs(state(coarse) - state(finest)).max()
    e_fine = np.abs(state(fine) - state(finest)).max()
    assert e_coarse > 1e-9 and np.log2(e_coarse / e_fine) > 7.0, (e_coarse, e_fine)
    a_coarse = _errors(coarse, ref)["alpha_max"].max()
    a_fine = _errors(fine, ref)["alpha_max"].max()
    assert a_coarse > 1e-9 and np.log2(a_coarse / a_fine) > 6.0, (a_coarse, a_fine)


def test_batch_independent(case):
    """A trajectory's numbers and step count do not depend on the batch it is integrated in.

    Batches of two and four compile to the same vector code. (A batch of one compiles to scalar
    code whose stage sums XLA may order differently: the last bit of the state can differ.)
    """
    model, y0, run, _ = case
    batch = run(model, y0, full_model.DEFAULT_STEP)
    steps = np.asarray(batch.steps)
    assert len(set(steps.tolist())) == 4  # each trajectory takes its own number of steps
    for pair in ([0, 2], [3, 1]):
        sub = run(jax.tree.map(lambda x: x[np.array(pair)], model), jax.tree.map(lambda x: x[np.array(pair)], y0), full_model.DEFAULT_STEP)
        for name in ("alpha_max", "alpha_min", "beta_bar", "steps"):
            np.testing.assert_array_equal(np.asarray(getattr(sub, name)), np.asarray(getattr(batch, name))[pair], name)
        for a, b in zip(sub.final, batch.final):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[pair])
