"""The generic optimiser and sensitivities (`nanosat_jax.optimise`): known optima (an analytic
quadratic programme, the planar design rule), both gradient modes, the sensitivity table against
central differences, and the design optimised under the full model (`design.full_model_probability`:
its forward-mode gradient against central differences, an optimisation run checked by
`design.confirm` under the full model on fresh draws)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nanosat_jax as nj
from nanosat_jax import design as D
from nanosat_jax import optimise as O
from nanosat_jax import probability as P
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.full_model import FullModel
from nanosat_jax.sampling import NormalRates, SeparationSampler

ATM = USSA76()
H = 300e3
DEG = np.pi / 180
N = 50_000  # one block of `plain_monte_carlo`


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


# ------------------------------------------------------------------ the optimiser alone
@pytest.mark.parametrize("grad_mode", O.GRAD_MODES)
def test_quadratic_programme_with_one_active_constraint(grad_mode):
    """min Σ ((x_i − t_i)/s_i)² s.t. (cm_x − c)/s_0 ≤ 0 over three free variables (three fixed):
    the optimum is x = t but cm_x = c, with the KKT multiplier λ = 2 (t_0 − c)/s_0."""
    base = D.CubeSatDesign(cm_x=0.02, feather_length=0.1, feather_cant=0.3, num=31)
    lower = base.replace(cm_x=-0.02, feather_length=0.05, feather_cant=0.1)
    upper = base.replace(cm_x=0.10, feather_length=0.30, feather_cant=1.2)
    bounds = D.Bounds(lower, upper)
    assert bounds.free() == ("cm_x", "feather_length", "feather_cant")
    target = {"cm_x": 0.06, "feather_length": 0.2, "feather_cant": 0.7}
    scale = {"cm_x": 0.01, "feather_length": 0.1, "feather_cant": 0.5}
    c = 0.04
    objective = lambda d: sum(((getattr(d, k) - t) / scale[k]) ** 2 for k, t in target.items())  # noqa: E731
    constraints = lambda d: jnp.atleast_1d((d.cm_x - c) / scale["cm_x"])  # noqa: E731
    r = O.optimise(objective, constraints, base, bounds, grad_mode=grad_mode)
    assert r.feasible
    np.testing.assert_allclose(float(r.design.cm_x), c, atol=1e-7)
    for k in ("feather_length", "feather_cant"):
        np.testing.assert_allclose(float(getattr(r.design, k)), target[k], rtol=1e-6)
    for k in ("deployed_units", "jx_scale", "jn_scale"):  # fixed by the bounds
        assert float(getattr(r.design, k)) == float(getattr(base, k))
    np.testing.assert_allclose(r.multipliers, [2 * (target["cm_x"] - c) / scale["cm_x"]], rtol=1e-4)
    # Bounds that fix every variable leave the start where it is (the default inner count: in
    # reverse mode the same problem structure, so the inner solve compiled above serves it).
    fixed = O.optimise(objective, constraints, base, D.Bounds(base, base), outer=2, grad_mode=grad_mode)
    assert D.Bounds(base, base).free() == ()
    got, start = fixed.design.variables(), base.variables()
    assert got.keys() == start.keys()
    for k in start:
        assert float(got[k]) == pytest.approx(float(start[k])), k


@pytest.mark.parametrize("grad_mode", O.GRAD_MODES)
def test_inner_solve_on_rosenbrock_and_next_to_a_nan_region(grad_mode):
    """No active constraint, so the L-BFGS inner solves alone: Rosenbrock's valley in two scaled
    design variables from its classic start (−1.2, 1) reaches the minimum (1, 1); and a barrier
    objective −log(1 − ((u − 1)/1.5)²), NaN for |u − 1| ≥ 1.5, from next to its wall, where the
    first trial step lands in the NaN region: the line search shrinks it and still finds u = 1."""
    base = D.CubeSatDesign(cm_x=0.02, feather_length=0.1, feather_cant=0.3, num=31)
    bounds = D.Bounds(base.replace(cm_x=-0.02, feather_length=0.05), base.replace(cm_x=0.10, feather_length=0.30))
    uv = lambda d: ((d.cm_x - 0.02) / 0.02, (d.feather_length - 0.1) / 0.05)  # noqa: E731
    never = lambda d: jnp.atleast_1d(-1.0 + 0.0 * d.cm_x)  # noqa: E731

    def rosenbrock(d):
        u, v = uv(d)
        return (1 - u) ** 2 + 100 * (v - u * u) ** 2

    r = O.optimise(rosenbrock, never, base.replace(cm_x=0.02 - 1.2 * 0.02, feather_length=0.15), bounds,
                   grad_mode=grad_mode)
    np.testing.assert_allclose([float(c) for c in uv(r.design)], [1.0, 1.0], atol=1e-8)
    assert r.objective < 1e-16
    non_finite = []

    def barrier(d):
        u, v = uv(d)
        f = -jnp.log(1 - ((u - 1) / 1.5) ** 2) + (v - 1) ** 2
        jax.debug.callback(lambda x: non_finite.append(not np.isfinite(x)), f)
        return f

    r = O.optimise(barrier, never, base.replace(cm_x=0.02 + 2.45 * 0.02, feather_length=0.29), bounds,
                   grad_mode=grad_mode)
    assert any(non_finite)
    np.testing.assert_allclose([float(c) for c in uv(r.design)], [1.0, 1.0], atol=1e-8)
    assert np.isfinite(r.objective)


def test_a_gradient_that_does_not_descend_leaves_the_start():
    """A gradient of the wrong sign: every trial step along −∇f raises f, so no step meets the
    sufficient-decrease condition; each line search gives up after its trials and the design
    stays at the start, finite (no step is taken on a failed search)."""
    base = D.CubeSatDesign(cm_x=0.03, feather_count=0, num=31)
    bounds = D.Bounds(base.replace(cm_x=0.001), base.replace(cm_x=0.07))

    @jax.custom_jvp
    def misleading(x):
        return (x - 0.05) ** 2

    misleading.defjvp(lambda p, t: (misleading(p[0]), -2.0 * (p[0] - 0.05) * t[0]))
    r = O.optimise(lambda d: misleading(d.cm_x), lambda d: jnp.atleast_1d(-1.0 + 0.0 * d.cm_x), base, bounds)
    assert float(r.design.cm_x) == pytest.approx(0.03, rel=1e-12)
    assert r.objective == pytest.approx((0.03 - 0.05) ** 2, rel=1e-12)
    # The same objective with its true gradient reaches the minimum.
    r = O.optimise(lambda d: (d.cm_x - 0.05) ** 2 / 1e-4, lambda d: jnp.atleast_1d(-1.0 + 0.0 * d.cm_x), base, bounds)
    assert float(r.design.cm_x) == pytest.approx(0.05, abs=1e-9)


@pytest.mark.parametrize(
    "kwargs, field",
    [({"grad_mode": "jvp"}, "grad_mode"), ({"outer": 0}, "outer"), ({"inner": 1.5}, "inner"),
     ({"rho": -1.0}, "rho"), ({"rho_growth": 0.5}, "rho_growth")],
)
def test_bad_options_name_the_field(kwargs, field):
    box = D.CubeSatDesign(cm_x=0.03, feather_count=0, num=31)
    bounds = D.Bounds(box.replace(cm_x=0.001), box.replace(cm_x=0.07))
    with pytest.raises(ValueError, match=field):
        O.optimise(lambda d: d.cm_x, lambda d: jnp.atleast_1d(-d.cm_x), box, bounds, **kwargs)


@pytest.mark.parametrize("grad_mode", O.GRAD_MODES)
def test_optimiser_reproduces_planar_design_rule(grad_mode):
    """|a| = σ² ln(1/(1 − p*)) / (2 sin²(α*/2)) from two starts, with the analytic and the
    conditional-MC probability both as constraints (one compilation per mode), confirmed by an
    independent 10⁵-sample plain Monte Carlo; reverse- and forward-mode gradients alike."""
    sigma = 1e-3
    sampler = SeparationSampler(NormalRates(0.0, sigma, sigma), alpha0=0.0)
    req = D.Requirement(30 * DEG, 0.9, H, sampler, ATM)
    draws = P.RateNoise.draw(sampler, jax.random.key(9), 512)
    box = D.CubeSatDesign(cm_x=0.03, feather_count=0, num=31)  # the box's m0 is exact at any num
    bounds = D.Bounds(box.replace(cm_x=0.001), box.replace(cm_x=0.07))

    def constraints(d):
        paths = [D.probability_of(d, req, draws, path) for path in ("planar", "mc")]
        return jnp.stack([D.probability_constraint(p, req.p_star) for p in paths])

    objective = lambda d: d.cm_x / 0.01  # least static margin that meets the requirement  # noqa: E731
    a_rule = float(P.planar_required_a(req.alpha_star, req.p_star, sigma))
    best, runs = O.optimise_multistart(objective, constraints, [box.replace(cm_x=0.01), box.replace(cm_x=0.06)], bounds,
                                      grad_mode=grad_mode)
    for r in runs:
        assert r.feasible
        np.testing.assert_allclose(float(D.restoring_magnitude(r.design, req)), a_rule, rtol=1e-6)
        np.testing.assert_allclose(r.constraints, 0.0, atol=1e-6)
    mc = D.confirm(best.design, req, jax.random.key(10), n=2 * N)
    assert abs(mc["p"] - req.p_star) < 2 * mc["p_se"], mc


def test_sensitivity_table():
    """The reverse- and forward-mode tables agree; entries vs central differences and identities."""
    sampler = SeparationSampler(NormalRates(1e-3, 3e-3, 3e-3))
    draws = P.RateNoise.draw(sampler, jax.random.key(12), 256)
    d = D.CubeSatDesign(cm_x=0.03, feather_count=0)

    def quantities(design, rates):
        sat = design.satellite()
        return {
            "P": P.stabilization_probability(sat, draws, rates, 30 * DEG, H, ATM)[0],
            "a": sat.restoring_coefficient(H, ATM),
        }

    table = O.sensitivities(quantities, d, sampler.rates)
    forward = O.sensitivities(quantities, d, sampler.rates, mode="forward")
    assert list(forward) == list(table)
    for name, row in table.items():
        assert list(forward[name]) == list(row)
        scale = max(abs(v) for v in row.values())
        for k, v in row.items():  # exact zeros (the box has no feathers) may round differently
            assert forward[name][k] == pytest.approx(v, rel=1e-10, abs=1e-13 * scale), (name, k)
    with pytest.raises(ValueError, match="reverse"):
        O.sensitivities(quantities, d, sampler.rates, mode="jvp")
    # Central differences of P (common random numbers) w.r.t. cm_x and the σ scale.
    p_at = jax.jit(lambda x, s: quantities(d.replace(cm_x=x), jax.tree.map(lambda v: v * s, sampler.rates))["P"])
    assert table["P"]["cm_x"] == pytest.approx(float(_fd(lambda x: p_at(x, 1.0), 0.03, 1e-6)), rel=1e-5)
    assert table["P"]["sigma_scale"] == pytest.approx(float(_fd(lambda s: p_at(0.03, s), 1.0, 1e-5)), rel=1e-5)
    for name, row in table.items():
        assert set(row) == {"value", *D.VARIABLES, "sigma_x", "sigma_y", "sigma_z", "sigma_scale"}
        # Euler: d/ds at s = 1 of q(s σ) is Σ σ_i ∂q/∂σ_i.
        euler = sum(float(getattr(sampler.rates, k)) * row[k] for k in ("sigma_x", "sigma_y", "sigma_z"))
        assert row["sigma_scale"] == pytest.approx(euler, rel=1e-8, abs=1e-30)
    assert table["P"]["cm_x"] > 0 and table["P"]["sigma_scale"] < 0 and table["a"]["cm_x"] < 0
    # The box's m0 = −2Δ/l: a is linear in the centre-of-mass position.
    assert table["a"]["cm_x"] == pytest.approx(table["a"]["value"] / 0.03, rel=1e-6)
    assert table["a"]["jn_scale"] == pytest.approx(-table["a"]["value"], rel=1e-9)




# --------------------------------------------------------------- under the full model
# 380 km, |a|/n² ≈ 2–5 for the box below: the orbit's rotation and the gravity gradient lower
# P(α_max ≤ 40°) by ~0.1–0.2 against the closed form, so the two models' optima differ.
H_FULL = 380e3
FULL_SAMPLER = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(0.05)))
FULL_REQ = D.Requirement(40 * DEG, 0.8, H_FULL, FULL_SAMPLER, ATM)
BOX = D.CubeSatDesign(cm_x=0.05, feather_count=0, num=31)


def _shared_draws(key, n):
    """The closed form's draws and the zenith azimuths of the same separation states."""
    draws = P.RateNoise.draw(FULL_SAMPLER, key, n)
    states = FULL_SAMPLER.sample(key, n)
    np.testing.assert_array_equal(draws.omega(FULL_SAMPLER.rates), states.omega)
    return draws, states.psi0


def test_full_model_probability_gradient_against_central_differences():
    # A fine step: the step count is piecewise constant in cm_x, and at step 0.05 a change of it
    # moves α_max by far less than the differences resolve.
    model = FullModel(orbits=1, step=0.05)
    draws, psi0 = _shared_draws(jax.random.key(3), 512)

    def p_of(cm_x):
        return D.full_model_probability(BOX.replace(cm_x=cm_x), FULL_REQ, draws, psi0, n=32, model=model)[0]

    value_and_slope = jax.jit(lambda x: jax.jvp(p_of, (x,), (jnp.ones((), jnp.float64),)))
    at = lambda x: value_and_slope(jnp.asarray(x, jnp.float64))  # noqa: E731  (one dtype: one compile)
    value, slope = at(0.05)
    assert 0.1 < float(value) < 0.9
    h = 1e-6
    fd = (at(0.05 + h)[0] - at(0.05 - h)[0]) / (2 * h)
    assert float(slope) == pytest.approx(float(fd), rel=1e-4)
    assert float(slope) > 1.0  # per m: more static margin, higher P
    with pytest.raises(ValueError, match="H_star"):
        D.full_model_probability(BOX, D.Requirement(40 * DEG, 0.8, H_FULL, FULL_SAMPLER, ATM, H_star=300e3), draws,
                                 psi0, n=32, model=model)
    with pytest.raises(ValueError, match="model"):
        D.full_model_probability(BOX, FULL_REQ, draws, psi0, n=32, model="full")


@pytest.mark.slow
def test_optimiser_meets_the_requirement_under_the_full_model():
    """Least static margin with P(α_max ≤ 40°) ≥ 0.8 under the full model (forward-mode gradients
    through `design.full_model_probability`): from a start that misses it, a few iterations reach
    it, `design.confirm` under the full model on fresh draws agrees with the optimiser's estimate
    within the standard errors, and the closed form alone calls that optimum over-designed."""
    model = FullModel(orbits=2, step=0.5)
    draws, psi0 = _shared_draws(jax.random.key(0), 1024)
    n = 64

    def constraints(d):
        p = D.full_model_probability(d, FULL_REQ, draws, psi0, n=n, model=model)[0]
        return jnp.atleast_1d(D.probability_constraint(p, FULL_REQ.p_star))

    @jax.jit
    def estimates(cm_x):  # one compilation for the start and the end
        d = BOX.replace(cm_x=cm_x)
        full = D.full_model_probability(d, FULL_REQ, draws, psi0, n=n, model=model)
        return full, P.stabilization_probability(d.satellite(), draws, FULL_SAMPLER.rates, FULL_REQ.alpha_star, H_FULL, ATM)

    (p0, _), _ = estimates(BOX.cm_x)
    assert float(p0) < FULL_REQ.p_star - 0.1  # the start misses the requirement
    bounds = D.Bounds(BOX.replace(cm_x=0.001), BOX.replace(cm_x=0.12))
    r = O.optimise(lambda d: d.cm_x / 0.01, constraints, BOX, bounds, outer=2, inner=4, grad_mode="forward")
    g0 = float(D.probability_constraint(p0, FULL_REQ.p_star))
    assert float(r.design.cm_x) > float(BOX.cm_x)
    assert r.constraints[0] < 0.1 * g0
    (p_end, se_end), (closed, closed_se) = estimates(r.design.cm_x)
    np.testing.assert_allclose(r.constraints[0], D.probability_constraint(p_end, FULL_REQ.p_star), rtol=1e-9)
    check = D.confirm(r.design, FULL_REQ, jax.random.key(1), n=4096, model=model, n_full=256)
    assert abs(check["p"] - float(p_end)) < 3 * math.hypot(check["p_se"], float(se_end)), (check, p_end, se_end)
    assert check["p"] > FULL_REQ.p_star - 3 * check["p_se"], check
    # The closed form on the same draws puts this optimum well above p*: its own optimum lies at
    # a smaller static margin.
    assert float(closed) > FULL_REQ.p_star + 3 * float(closed_se), (closed, closed_se)
