"""Direct integration: eq. (1) against the rigid-body model, energy, batching, scipy, descent."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nanosat_jax import integrate, motion, rigid_body
from nanosat_jax.atmosphere import USSA76
from nanosat_jax.constants import MU_EARTH, R_EARTH
from nanosat_jax.presets import samsat_qb50_like

A = -1.0  # s⁻²: time in units of the aerodynamic time scale, period ≈ 2π s at small amplitude

# The integrator's program depends on the batch shape, the step budget and the series length, not
# on the values of α0, ι, t1, rtol, atol or dt: one step budget (never reached) and SERIES times.
MAX_STEPS = 1_000_000
SERIES = 6001
BATCH = 16  # lanes of the batched solves

# (ω, α0, φ0, inertia ratio): the regimes the G formula has to survive.
CASES = {
    "near_planar": ((0.0, 0.35, 2e-3), 0.3, 0.0, 0.5),
    "strongly_spatial": ((0.4, 0.5, -0.6), 0.8, 1.1, 0.6),
    "fast_spin": ((8.0, 0.3, 0.2), 0.5, -0.7, 0.25),
    "alpha0_170deg": ((0.2, 0.1, 0.05), np.deg2rad(170.0), 2.0, 0.4),
}


def reduced_state(omega, alpha0, phi0, iota):
    omega = jnp.asarray(omega)
    alpha_dot0, omega_perp0 = motion.initial_rates(omega, phi0)
    R = iota * omega[0]
    G = R * jnp.cos(alpha0) + omega_perp0 * jnp.sin(alpha0)
    return R, G, alpha_dot0, omega_perp0


def adaptive(rtol=1e-10, atol=1e-12):
    """Options of an adaptive solve: tolerances (the library's defaults) and MAX_STEPS."""
    return dict(rtol=rtol, atol=atol, max_steps=MAX_STEPS)


def fixed(dt):
    """Options of a fixed-step solve: the step dt and MAX_STEPS."""
    return dict(dt=dt, max_steps=MAX_STEPS)


TIGHT = adaptive(1e-12, 1e-14)
FINAL = integrate.SaveFinal()


def series(t1, n=SERIES):
    """`SaveSeries` of SERIES equally spaced times on [0, t1], and the stride that keeps n of them."""
    stride, rest = divmod(SERIES - 1, n - 1)
    assert rest == 0
    return integrate.SaveSeries(np.linspace(0.0, t1, SERIES)), stride


def eq1(R, G, alpha0, alpha_dot0, t1, save=FINAL, **options):
    """`integrate.simulate_angle_of_attack` at a = A."""
    return integrate.simulate_angle_of_attack(R, G, A, alpha0, alpha_dot0, t1, save=save, **options)


def rigid(omega, alpha0, phi0, iota, t1, save, **options):
    """`integrate.simulate_rigid_body` from (ω, α0, φ0) at a = A and ι = iota."""
    model = rigid_body.RigidBodyModel(A, iota)
    y0 = rigid_body.initial_state(np.asarray(omega, np.float64), alpha0, phi0)
    return model, integrate.simulate_rigid_body(model, *y0, t1, save=save, **options)


def measured_period(ts, alpha):
    """Mean spacing of the maxima of a sampled α(t) (parabolic peak interpolation)."""
    i = np.where((alpha[1:-1] > alpha[:-2]) & (alpha[1:-1] >= alpha[2:]))[0] + 1
    y0, y1, y2 = alpha[i - 1], alpha[i], alpha[i + 1]
    peaks = ts[i] + 0.5 * (ts[1] - ts[0]) * (y0 - y2) / (y0 - 2 * y1 + y2)
    return np.mean(np.diff(peaks))


@pytest.mark.parametrize("name", list(CASES))
def test_eq1_reproduces_rigid_body_over_20_periods(name):
    omega, alpha0, phi0, iota = CASES[name]
    R, G, alpha_dot0, _ = reduced_state(omega, alpha0, phi0, iota)
    # A first pass finds the α period, then both models run over 20 of them.
    probe_at, _ = series(60.0)
    probe = eq1(R, G, alpha0, alpha_dot0, 60.0, probe_at, **TIGHT)
    period = measured_period(np.asarray(probe_at.ts), np.abs(np.asarray(probe[0])))
    save, _ = series(20 * period)
    model, rb = rigid(omega, alpha0, phi0, iota, 20 * period, save, **TIGHT)
    reduced = eq1(R, G, alpha0, alpha_dot0, 20 * period, save, **TIGHT)
    alpha_rb = np.asarray(rigid_body.angle_of_attack(rb[1]))
    alpha_eq1 = np.abs(np.asarray(reduced[0]))
    assert np.ptp(alpha_rb) > 1e-2  # it really oscillates
    np.testing.assert_allclose(alpha_eq1, alpha_rb, rtol=0, atol=1e-7)
    # R, G, E are conserved by the rigid body: the reduced model's constants are the right ones.
    R_t, G_t, E_t = rigid_body.invariants(model, rb)
    np.testing.assert_allclose(G_t, G, rtol=0, atol=1e-9 * (abs(float(G)) + abs(float(R)) + 1))


def test_article_printed_G_fails_the_same_check():
    """The misprinted G (sin/cos swapped, docs/physics.md) is caught by the rigid-body comparison."""
    omega, alpha0, phi0, iota = CASES["strongly_spatial"]
    R, _, alpha_dot0, _ = reduced_state(omega, alpha0, phi0, iota)
    wy, wz = omega[1], omega[2]
    G_printed = R * np.cos(alpha0) + (-wy * np.cos(phi0) + wz * np.sin(phi0)) * np.sin(alpha0)
    save, k = series(20.0, 201)
    _, rb = rigid(omega, alpha0, phi0, iota, 20.0, save, **adaptive())
    printed = eq1(R, G_printed, alpha0, alpha_dot0, 20.0, save, **adaptive())
    alpha_rb = rigid_body.angle_of_attack(np.asarray(rb[1])[::k])
    assert np.max(np.abs(np.abs(np.asarray(printed[0])[::k]) - alpha_rb)) > 1e-2


def test_planar_motion_through_zero_matches_rigid_body():
    """G = R exactly: eq. (1) integrates through α = 0 (signed α) without NaN."""
    omega, alpha0, phi0, iota = (0.0, 0.6, 0.0), 0.4, 0.0, 0.5
    R, G, alpha_dot0, _ = reduced_state(omega, alpha0, phi0, iota)
    assert float(G) == float(R) == 0.0
    save, k = series(30.0, 601)
    alpha = np.asarray(eq1(R, G, alpha0, alpha_dot0, 30.0, save, **TIGHT)[0])[::k]
    _, rb = rigid(omega, alpha0, phi0, iota, 30.0, save, **TIGHT)
    assert np.all(np.isfinite(alpha)) and np.min(alpha) < -0.3  # passed through zero
    np.testing.assert_allclose(np.abs(alpha), rigid_body.angle_of_attack(np.asarray(rb[1])[::k]), atol=1e-8)


def test_energy_conserved_over_100_periods_on_mixed_batch():
    rng = np.random.default_rng(0)
    n = BATCH
    alpha0 = rng.uniform(0.05, 3.0, n)
    alpha_dot0 = rng.normal(0, 0.5, n)
    R = rng.normal(0, 0.8, n)
    G = R * np.cos(alpha0) + rng.normal(0, 0.5, n) * np.sin(alpha0)
    E0 = motion.energy(alpha0, alpha_dot0, R, G, A)
    assert np.min(np.abs(E0)) > 1e-2
    t1 = 100 * 2 * np.pi * 1.5  # ≥ 100 periods for all members (periods ≤ 1.5 × 2π here)
    out = eq1(R, G, alpha0, alpha_dot0, t1, **adaptive(1e-13, 1e-15))
    E1 = motion.energy(out[0], out[1], R, G, A)
    np.testing.assert_array_less(np.abs(E1 - E0) / np.abs(E0), 1e-9)


def test_vmapped_batch_equals_single_solves():
    # Near-planar passes α_min ~ 1e-3 in milliseconds: no fixed step of 0.01 s resolves it.
    cases = [c for name, c in CASES.items() if name != "near_planar"]
    omega, alpha0, phi0, iota = (np.array(x) for x in zip(*cases))
    R, G, alpha_dot0, _ = jax.vmap(reduced_state)(omega, alpha0, phi0, iota)
    # The batch repeats the three cases to the BATCH lanes of the energy test: one compiled shape.
    lanes = [np.resize(np.asarray(x), BATCH) for x in (R, G, alpha0, alpha_dot0)]
    # Fixed step: the same arithmetic per lane, so the batch reproduces single solves to rounding.
    # Adaptive: XLA's vectorised sin/cos differ from the scalar ones in the last bit, which can
    # flip a step acceptance, so lanes agree to the solver tolerance rather than to rounding.
    for opts, tol in ((fixed(0.01), 1e-12), (TIGHT, 1e-9)):
        batch = [np.asarray(x) for x in eq1(*lanes, 25.0, **opts)]
        for i in range(len(alpha0)):
            single = eq1(R[i], G[i], alpha0[i], alpha_dot0[i], 25.0, **opts)
            np.testing.assert_allclose(batch[0][i], single[0], rtol=tol)
            np.testing.assert_allclose(batch[1][i], single[1], rtol=tol)


def test_new_float_values_compile_nothing(compilations):
    """Python floats for the state, the final time, the tolerances and the step are values, not
    parts of the program (eqx.filter_jit makes a Python float static): other values compile nothing."""
    for opts in (fixed(0.01), TIGHT):
        eq1(0.3, 0.2, 0.5, 0.1, 1.0, **opts)
    with compilations() as compiled:
        out = [eq1(0.4, -0.1, 1.2, -0.3, 2.5, **fixed(0.02)), eq1(0.4, -0.1, 1.2, -0.3, 2.5, **adaptive(1e-11, 1e-13))]
        jax.block_until_ready(out)
    assert compiled == []


@pytest.mark.parametrize("where, options", [("rtol", adaptive(-1e-10)), ("atol", adaptive(atol=float("nan"))),
                                            ("dt", fixed(0.0)), ("max_steps", dict(max_steps=0))])
def test_bad_solver_options_are_refused(where, options):
    with pytest.raises(ValueError, match=f"simulate_angle_of_attack: {where}"):
        eq1(0.3, 0.2, 0.5, 0.1, 1.0, **options)


@pytest.mark.parametrize("name", ["strongly_spatial", "fast_spin", "alpha0_170deg"])
def test_eq1_matches_scipy_dop853(name):
    omega, alpha0, phi0, iota = CASES[name]
    R, G, alpha_dot0, _ = (float(x) for x in reduced_state(omega, alpha0, phi0, iota))

    def rhs(t, y):  # the printed eq. (1), independent of the library's rewritten form
        al, ad = y
        return [ad, A * np.sin(al) - (G - R * np.cos(al)) * (R - G * np.cos(al)) / np.sin(al) ** 3]

    save, k = series(30.0, 31)
    ts = np.asarray(save.ts)[::k]
    ref = solve_ivp(rhs, (0, 30.0), [alpha0, alpha_dot0], method="DOP853", rtol=1e-11, atol=1e-13, t_eval=ts)
    ours = [np.asarray(x)[::k] for x in eq1(R, G, alpha0, alpha_dot0, 30.0, save, **TIGHT)]
    np.testing.assert_allclose(ours[0], ref.y[0], atol=1e-8)
    np.testing.assert_allclose(ours[1], ref.y[1], atol=1e-8)


def test_fixed_step_converges_to_adaptive():
    omega, alpha0, phi0, iota = CASES["strongly_spatial"]
    R, G, alpha_dot0, _ = reduced_state(omega, alpha0, phi0, iota)
    ref = eq1(R, G, alpha0, alpha_dot0, 10.0, **adaptive(1e-13, 1e-15))
    errors = []
    for dt in (0.1, 0.05):
        stepped = eq1(R, G, alpha0, alpha_dot0, 10.0, **fixed(dt))
        errors.append(abs(float(stepped[0]) - float(ref[0])))
    assert errors[1] < 1e-7
    assert errors[0] / errors[1] > 2**6  # 8th-order method: halving dt gains ~2⁸


def test_extremes_match_dense_series():
    omega, alpha0, phi0, iota = CASES["strongly_spatial"]
    R, G, alpha_dot0, _ = reduced_state(omega, alpha0, phi0, iota)
    ts = np.linspace(0, 40.0, 200_001)
    dense = np.abs(np.asarray(eq1(R, G, alpha0, alpha_dot0, 40.0, integrate.SaveSeries(ts), **TIGHT)[0]))
    ext = eq1(R, G, alpha0, alpha_dot0, 40.0, integrate.SaveExtremes(num=1024), **TIGHT)
    # ~160 samples per period: the Newton-refined extremes beat the raw 1024-sample grid by far.
    np.testing.assert_allclose(ext.alpha_max, dense.max(), atol=1e-8)
    np.testing.assert_allclose(ext.alpha_min, dense.min(), atol=1e-8)
    np.testing.assert_allclose(ext.final[0], eq1(R, G, alpha0, alpha_dot0, 40.0, **TIGHT)[0], atol=1e-9)


def test_separation_entry_point_with_satellite():
    from scipy.optimize import brentq

    sat = samsat_qb50_like()
    key = jax.random.PRNGKey(0)
    # Test-side inputs and checks in numpy: eager jnp compiles a small program per operation.
    omega = np.deg2rad(0.1) * np.asarray(jax.random.normal(key, (8, 3))) * np.array([1 / 3, 1, 1])
    alpha0 = np.full(8, np.deg2rad(1.0))
    phi0 = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    out = integrate.simulate_separation(sat, omega, alpha0, phi0, 380e3, 1e5, save=integrate.SaveExtremes(num=4096), rtol=1e-10, atol=1e-12)
    alpha_max = np.asarray(out.alpha_max)
    assert alpha_max.shape == (8,)
    assert np.all(np.isfinite(alpha_max)) and np.all(alpha_max > alpha0 - 1e-12)
    # Independent check: α_max is the turning point E = V_eff(α) of the printed eq. (4) beyond α0.
    R, G, a, E = (np.asarray(x) for x in motion.motion_constants(omega, alpha0, phi0, sat, 380e3))
    checked = 0
    for i in range(8):
        V = lambda x: (R[i] ** 2 + G[i] ** 2 - 2 * R[i] * G[i] * np.cos(x)) / (2 * np.sin(x) ** 2) + a * np.cos(x) - E[i]
        if V(np.deg2rad(170.0)) < 0:
            continue  # libration reaches beyond 170°: too close to the separatrix for this check
        root = brentq(V, float(alpha0[i]) - 1e-9, np.deg2rad(170.0), xtol=1e-14)
        np.testing.assert_allclose(alpha_max[i], root, atol=1e-7)
        checked += 1
    assert checked >= 4


def test_descent_rate_is_circular_orbit_energy_decay():
    sat = samsat_qb50_like()
    atm = USSA76()
    y = (jnp.asarray(0.2), jnp.asarray(0.0), jnp.asarray(350e3))
    _, _, H_dot = integrate.descent_vector_field(0.0, y, (0.0, 0.0, sat, atm))
    r = R_EARTH + 350e3
    expected = -float(sat.ballistic_coefficient(0.2)) * float(atm.density(350e3)) * np.sqrt(MU_EARTH * r)
    np.testing.assert_allclose(H_dot, expected, rtol=1e-13)


def test_descent_matches_scipy():
    sat = samsat_qb50_like()
    atm = USSA76(smooth=False)
    R, G, alpha0, alpha_dot0, H0 = 1e-4, 2e-4, 0.3, 1e-3, 340e3
    t1 = 20_000.0
    out = integrate.simulate_descent(sat, atm, R, G, alpha0, alpha_dot0, H0, t1, rtol=1e-11, atol=1e-13)
    m0, S, l, Jn = (float(x) for x in (sat.m0, sat.S, sat.l, sat.Jn))
    coeffs = np.asarray(sat.ballistic_coeffs)

    def rhs(t, y):  # printed eqs. (1), (2) with the 300–350 km band of the table (numpy only)
        al, ad, H = y
        r = R_EARTH + H
        rho = 1.916e-11 * np.exp(-(H - 300e3) / 49.755e3)
        V = np.sqrt(MU_EARTH / r)
        q = 0.5 * rho * V**2
        a = m0 * q * S * l / Jn
        beta = np.polyval(coeffs[::-1], np.cos(al))
        g = MU_EARTH / r**2
        return [ad, a * np.sin(al) - (G - R * np.cos(al)) * (R - G * np.cos(al)) / np.sin(al) ** 3,
                -2 * beta * q * V / g]

    ref = solve_ivp(rhs, (0, t1), [alpha0, alpha_dot0, H0], method="DOP853", rtol=1e-11, atol=1e-13)
    assert 300e3 < ref.y[2, -1] < H0  # stayed inside the table band the reference uses
    np.testing.assert_allclose(out[0], ref.y[0, -1], atol=1e-7)
    np.testing.assert_allclose(out[2], ref.y[2, -1], rtol=1e-11)
    assert 10.0 < H0 - float(out[2]) < 5e3  # it descends, by a plausible amount in 5.5 h
