"""The β(α) models of `nanosat_jax.ballistic`: their averages against an independent time average
(scipy quadrature on the roots of the energy cubic, found by numpy), the series against an exact
model of the same polynomial, β of the flow direction against β(α), and the refusals."""

import functools
import json
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import nanosat_jax as nj
from nanosat_jax import _io, aero, descent, monte_carlo
from nanosat_jax.ballistic import BallisticModel, CosSeries, ExactBallistic, ballistic_model, check_model
from nanosat_jax.closed_form import Oscillation
from nanosat_jax.presets import samsat_qb50_like

SAT = samsat_qb50_like()
COEFFS = np.array([0.0162, 0.0041, -0.0073, 0.0025, 0.0011])  # m²/kg, a degree-4 eq. (3) series
# (α_max rad, R rad/s, G rad/s, a s⁻²): small, medium and large swings (the last m ≈ 0.97),
# with and without roll.
CASES = [(0.2, 0.0, 1e-4, -3e-5), (1.0, 1e-3, 1.2e-3, -3e-5), (2.0, 4e-3, -1e-3, -2e-5), (2.9, 2e-3, 3e-4, -5e-5)]
BOX = (0.1, 0.34, 2.0)  # width, length (m), mass (kg)
# Swings through 90° (the box's kink): α_max 1.7 … 2.9 rad, α_min 0.01 … 0.64 rad, with and without roll.
KINK_CASES = [(1.7, 1e-3, 1.2e-3, -3e-5), (2.0, 4e-3, -1e-3, -2e-5), (2.5, 0.0, 1e-4, -3e-5),
              (2.9, 2e-3, 3e-4, -5e-5), (2.0, -2e-3, 5e-4, -4e-5)]
# Every case above and one swing below 90°: the one batch the averages compile for (one shape).
BATCH = CASES + KINK_CASES + [(1.5, 1e-3, 1.1e-3, -3e-5)]


def _constants(alpha_max, R, G, a):
    """(R, G, a, E) of the libration whose turning point is α_max (α̇ = 0 there)."""
    w_perp = (G - R * np.cos(alpha_max)) / np.sin(alpha_max)
    return R, G, a, 0.5 * (w_perp**2 + R**2) + a * np.cos(alpha_max)


def _time_average(fn, R, G, a, E, kinks=()):
    """(1/T)∫ fn(α(t)) dt over one period, independently of the library: with u = cos α,
    u̇² = f(u) = (1 − u²)(2(E − a u) − R²) − (G − R u)² = 2a (u − r1)(u − r2)(u − r3) (numpy
    roots); u swings between r2 < r1, and u = m + h cos θ makes dt = dθ/√(−2a (u − r3)).
    ``kinks`` (angles of α, rad) inside the swing are break points of the quadrature."""
    cubic = [2 * a, -(2 * E - R**2) - R**2, -2 * a + 2 * G * R, 2 * E - R**2 - G**2]
    r = np.sort(np.roots(cubic).real)  # r3 < r2 < r1
    r3, r2, r1 = r
    m, h = 0.5 * (r1 + r2), 0.5 * (r1 - r2)
    u = lambda th: m + h * np.cos(th)  # noqa: E731
    w = lambda th: 1.0 / np.sqrt(-2 * a * (u(th) - r3))  # noqa: E731
    points = [np.arccos((np.cos(k) - m) / h) for k in kinks if r2 < np.cos(k) < r1] or None
    num = quad(lambda th: fn(np.arccos(np.clip(u(th), -1.0, 1.0)), u(th), r2, r1) * w(th), 0, np.pi,
               epsabs=0, epsrel=1e-13, limit=200, points=points)[0]
    return num / quad(w, 0, np.pi, epsabs=0, epsrel=1e-13, limit=200)[0]


_from_alpha_max = eqx.filter_jit(Oscillation.from_alpha_max)


@functools.cache
def _batch():
    """The oscillations of BATCH (one compiled shape for every average of the file)."""
    return _from_alpha_max(*(np.asarray(v) for v in zip(*BATCH)))


@eqx.filter_jit
def _averages(model, osc):
    """(β̄, μ, ⟨y⟩) of ``model`` on ``osc``: one program per model (a model's fn is static)."""
    mu, y = model.swing_means(osc)
    return model.mean(osc), mu, y


def _smooth(alpha):
    """A smooth non-polynomial β(α), m²/kg."""
    return 0.02 + 0.01 * jnp.sin(alpha) + 0.003 * jnp.exp(jnp.cos(alpha))


def _poly(alpha):
    return np.polynomial.polynomial.polyval(np.cos(alpha), COEFFS)


@pytest.mark.parametrize("case", CASES)
def test_averages_are_the_time_averages(case):
    """β̄ = ⟨β⟩ (eq. 6) and μ = ⟨β y⟩/⟨β⟩, y = (cos α − x1)/A, of the series, and those of an exact
    model (a smooth non-polynomial β: quadrature), against the independent time average."""
    i, consts = BATCH.index(case), _constants(*case)
    osc = _batch()
    mean, mu, _ = (np.asarray(v)[i] for v in _averages(CosSeries(COEFFS), osc))
    beta = _time_average(lambda al, u, lo, hi: _poly(al), *consts)
    beta_y = _time_average(lambda al, u, lo, hi: _poly(al) * (u - lo) / (hi - lo), *consts)
    assert mean == pytest.approx(beta, rel=1e-11, abs=0)
    assert mu == pytest.approx(beta_y / beta, rel=1e-10, abs=1e-13)

    mean, mu, _ = (np.asarray(v)[i] for v in _averages(ExactBallistic(_smooth), osc))
    smooth_np = lambda al: 0.02 + 0.01 * np.sin(al) + 0.003 * np.exp(np.cos(al))  # noqa: E731
    beta = _time_average(lambda al, u, lo, hi: smooth_np(al), *consts)
    beta_y = _time_average(lambda al, u, lo, hi: smooth_np(al) * (u - lo) / (hi - lo), *consts)
    assert mean == pytest.approx(beta, rel=1e-11, abs=0)
    assert mu == pytest.approx(beta_y / beta, rel=1e-10, abs=1e-13)


def test_series_and_exact_model_of_the_same_polynomial_agree():
    """Eq. (6) and the binomial shift of ⟨y^j⟩ against quadrature of the same β(α), on a batch
    (jit): means, swing means, and the plain ⟨y⟩ that `descent` takes from the same call."""
    osc = _batch()
    series = CosSeries(COEFFS)
    exact = ExactBallistic(lambda alpha: jnp.polyval(jnp.asarray(COEFFS[::-1]), jnp.cos(alpha)))
    (m_s, mu_s, y_s), (m_e, mu_e, y_e) = _averages(series, osc), _averages(exact, osc)
    np.testing.assert_allclose(m_s, m_e, rtol=1e-12, atol=0)
    np.testing.assert_allclose(mu_s, mu_e, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(y_s, y_e, rtol=1e-13, atol=0)
    # `descent.mean_swing` is the model's swing mean (both eager: the same operations).
    np.testing.assert_array_equal(descent.mean_swing(osc, "drag", series), series.swing_mean(osc))
    np.testing.assert_array_equal(descent.mean_swing(osc, "drag", exact), exact.swing_mean(osc))
    np.testing.assert_array_equal(descent.mean_swing(osc, "article"), exact.swing_means(osc)[1])  # w = 1


def test_gradient_reaches_the_coefficients():
    """β̄ is linear in the coefficients: dβ̄/da_σi = ⟨cosⁱα⟩ (coeffs an array leaf, traced;
    reverse mode, one row per swing)."""
    osc = _batch()
    grad = jax.jit(jax.jacrev(lambda c, o: CosSeries(c).mean(o)))(COEFFS, osc)
    np.testing.assert_allclose(grad, osc.mean_cos_powers(COEFFS.size - 1), rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("model", [CosSeries(COEFFS), CosSeries(SAT.ballistic_coeffs),
                                   ExactBallistic(lambda al: aero.box_ballistic_coefficient(al, 0.1, 0.34, 2.0))],
                         ids=["series", "satellite", "box"])
def test_beta_of_the_flow_direction_is_beta_of_alpha(model):
    alpha = np.linspace(0.0, np.pi, 13)
    for phi in (0.0, 0.7, -2.5):
        e_V = (np.cos(alpha), np.sin(alpha) * np.cos(phi), np.sin(alpha) * np.sin(phi))
        np.testing.assert_allclose(model.of_flow(e_V), model(alpha), rtol=1e-13, atol=1e-16)
    if isinstance(model, CosSeries):
        np.testing.assert_allclose(model(alpha), np.polynomial.polynomial.polyval(np.cos(alpha), np.asarray(model.coeffs)),
                                   rtol=1e-14, atol=1e-17)


def test_default_is_the_satellites_series_and_records_describe():
    default = ballistic_model(SAT)
    assert isinstance(default, CosSeries) and isinstance(default, BallisticModel)
    np.testing.assert_array_equal(default.coeffs, SAT.ballistic_coeffs)
    np.testing.assert_array_equal(default(np.array([0.3, 2.0])), SAT.ballistic_coefficient(np.array([0.3, 2.0])))
    exact = ExactBallistic(_poly)
    assert ballistic_model(SAT, exact) is exact
    series_rec, exact_rec = json.loads(json.dumps(default.describe())), json.loads(json.dumps(exact.describe()))
    assert "eq. (6)" in series_rec["beta"] and series_rec["coeffs"] == np.asarray(SAT.ballistic_coeffs).tolist()
    assert "exact quadrature" in exact_rec["beta"] and exact_rec["fn"].endswith("_poly")
    assert nj.CosSeries is CosSeries and nj.ExactBallistic is ExactBallistic and nj.BallisticModel is BallisticModel


def test_exact_model_fingerprint_is_stable():
    """The checkpoint stamp of an exact model holds the function's code, not its address."""
    make = lambda: ExactBallistic(lambda alpha: aero.box_ballistic_coefficient(alpha, 0.1, 0.34, 2.0))  # noqa: E731
    a, b = _io.fingerprint(make()), _io.fingerprint(make())
    assert a == b and " at 0x" not in json.dumps(a)
    other = _io.fingerprint(ExactBallistic(lambda alpha: aero.box_ballistic_coefficient(alpha, 0.1, 0.3, 2.0)))
    assert other != a


def test_bad_input_names_the_argument():
    osc = _batch()
    with pytest.raises(ValueError, match=r"ballistic must be a BallisticModel.*CosSeries\(coeffs\)"):
        descent.mean_swing(osc, "drag", SAT.ballistic_coeffs)  # the old positional coeffs
    with pytest.raises(ValueError, match=r"ballistic must be a BallisticModel.*ExactBallistic\(fn\)"):
        ballistic_model(SAT, _poly)  # the old beta_fn
    with pytest.raises(ValueError, match="coupling='drag' needs the β model"):
        descent.mean_swing(osc, "drag")
    with pytest.raises(ValueError, match="coupling='drag' needs the β model"):
        descent.track(osc, jnp.array([-3e-5, -4e-5]), "drag")
    with pytest.raises(ValueError, match="where: ballistic must be"):
        check_model("series", "where: ballistic")
    with pytest.raises(ValueError, match="CosSeries: coeffs must be a non-empty 1-D array"):
        CosSeries(np.ones((2, 3)))
    with pytest.raises(ValueError, match="CosSeries: coeffs must be finite"):
        CosSeries([1.0, np.nan])
    with pytest.raises(ValueError, match="ExactBallistic: fn must be a function"):
        ExactBallistic(3.0)
    smp = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(1.0)))
    with pytest.raises(ValueError, match="separation_study: ballistic must be a BallisticModel"):
        monte_carlo.separation_study(SAT, smp, jax.random.PRNGKey(0), 10, ballistic=_poly, progress=False)
    with pytest.raises(ValueError, match="descent_study: ballistic must be a BallisticModel"):
        monte_carlo.descent_study(SAT, smp, jax.random.PRNGKey(0), 10, ballistic=SAT.ballistic_coeffs, progress=False)


def test_study_with_an_exact_model():
    """A study averages the exact model by quadrature and says so in its provenance; the exact
    model of the satellite's own series gives the series' β̄ (to the quadrature's rounding)."""
    smp = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(1.0)))
    own = ExactBallistic(lambda alpha: jnp.polyval(SAT.ballistic_coeffs[::-1], jnp.cos(alpha)))
    key = jax.random.PRNGKey(4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the closed form at 380 km is below validity.MIN_RATIO
        exact = monte_carlo.separation_study(SAT, smp, key, 64, ballistic=own, progress=False)
        series = monte_carlo.separation_study(SAT, smp, key, 64, progress=False)
    assert exact.provenance["inputs"]["beta"]["model"] == "ExactBallistic"
    assert series.provenance["inputs"]["beta"]["model"] == "CosSeries"
    np.testing.assert_array_equal(exact.samples["alpha_max"], series.samples["alpha_max"])
    np.testing.assert_allclose(exact.samples["beta_bar"], series.samples["beta_bar"], rtol=1e-10)


# ----------------------------------------------------------------- kinks of an exact β(α)
def _box(alpha):
    return aero.box_ballistic_coefficient(alpha, *BOX)


def _box_np(alpha):
    w, L, m = BOX
    return 2.0 * (w**2 * np.abs(np.cos(alpha)) + (4.0 / np.pi) * w * L * np.abs(np.sin(alpha))) / m


def test_box_has_one_kink_on_the_open_range():
    """The box's β(α) is smooth on (0, π) but at 90° (what config declares): the jumps of its
    second difference on a fine grid are all at the grid points next to π/2."""
    from nanosat_jax import config

    h = 1e-4
    x = np.arange(h, np.pi - h / 2, h)
    b = np.asarray(_box(x))
    jump = np.abs(np.diff((b[2:] - 2 * b[1:-1] + b[:-2]) / h**2))
    at = x[1:-2][jump > 1e-3]
    assert at.size and np.all(np.abs(at - np.pi / 2) < 2 * h)
    assert config.BOX_KINKS == (np.pi / 2,)
    cfg = {"satellite": {"box": {"width": 0.1, "length": 0.34, "mass": 2.0, "cm_offset": 0.034}}}
    assert config.satellite(cfg)[1].kinks == (np.pi / 2,)
    assert config.satellite({"satellite": {"preset": "samsat_qb50_like"}})[1].kinks == (np.pi / 2,)


@pytest.mark.parametrize("case", KINK_CASES)
def test_box_average_split_at_its_kink(case):
    """β̄ and μ = ⟨β y⟩/⟨β⟩ of the box with its kink declared against the time average split
    there (≤ 1e-10 relative); undeclared, the unsplit rule is off by more than 1e-7 (~1e-5)."""
    i, consts = BATCH.index(case), _constants(*case)
    osc = _batch()
    assert np.asarray(osc.alpha_min)[i] < np.pi / 2 < np.asarray(osc.alpha_max)[i]
    beta = _time_average(lambda al, u, lo, hi: _box_np(al), *consts, kinks=(np.pi / 2,))
    beta_y = _time_average(lambda al, u, lo, hi: _box_np(al) * (u - lo) / (hi - lo), *consts, kinks=(np.pi / 2,))
    mean, mu, _ = (np.asarray(v)[i] for v in _averages(ExactBallistic(_box, kinks=(np.pi / 2,)), osc))
    assert mean == pytest.approx(beta, rel=1e-10, abs=0)
    assert mu == pytest.approx(beta_y / beta, rel=1e-10, abs=0)
    assert abs(np.asarray(_averages(ExactBallistic(_box), osc)[0])[i] / beta - 1) > 1e-7


def test_kinks_outside_the_swing_leave_the_rule_bitwise():
    """A declared kink changes nothing (bitwise, compiled as the studies run it) for swings that do
    not contain it, for a smooth β and for the box, in a batch that mixes both kinds of swing;
    inside them the split rule agrees with the unsplit one for a smooth β to rounding."""
    osc = _batch()
    inside = (np.asarray(osc.alpha_min) < np.pi / 2) & (np.asarray(osc.alpha_max) > np.pi / 2)
    assert inside.any() and not inside.all()
    for fn in (_smooth, _box):
        plain, kinked = ExactBallistic(fn), ExactBallistic(fn, kinks=(np.pi / 2,))
        # Each model compiled by itself (in one program XLA could share the unsplit rule's
        # arithmetic between them, which would make the equality true by construction).
        for pv, kv in zip(_averages(plain, osc)[:2], _averages(kinked, osc)[:2]):  # β̄, μ
            pv, kv = np.asarray(pv), np.asarray(kv)
            np.testing.assert_array_equal(kv[~inside], pv[~inside])
            if fn is _smooth:
                np.testing.assert_allclose(kv[inside], pv[inside], rtol=1e-13, atol=0)
    # No kink declared: the functions of `closed_form` are the unsplit rule itself.
    direct, model, empty = eqx.filter_jit(lambda o: (o.mean_value(_smooth), ExactBallistic(_smooth).mean(o),
                                                     o.mean_value(_smooth, ())))(osc)
    np.testing.assert_array_equal(direct, model)
    np.testing.assert_array_equal(empty, direct)


def test_kinked_average_gradient_matches_central_differences():
    """d(β̄, μ)/d(α_max, R, G, a) with the split rule against central differences (the kink's
    position in the rule moves with the oscillation: the derivative includes it). One program
    (compiling dominates): forward Jacobians and the perturbed values of three swings, batched."""
    model = ExactBallistic(_box, kinks=(np.pi / 2,))

    def both(q):
        osc = Oscillation.from_alpha_max(*q)
        return jnp.stack([model.mean(osc), model.swing_mean(osc)])

    def one(p, steps):
        shifted = jnp.concatenate([p + jnp.diag(steps), p - jnp.diag(steps)])
        return jax.jacfwd(both)(p), jax.vmap(both)(shifted)

    p = np.array(KINK_CASES[:3])
    steps = 1e-6 * np.maximum(np.abs(p), 1e-3)
    jac, vals = (np.asarray(v) for v in jax.jit(jax.vmap(one))(jnp.asarray(p), jnp.asarray(steps)))
    assert np.all(np.isfinite(jac))
    fd = np.swapaxes(vals[:, :4] - vals[:, 4:], 1, 2) / (2 * steps[:, None, :])  # (case, output, parameter)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=0)


def test_kinked_isotropic_average_and_bad_kinks():
    """a ≥ 0 (tumbling): the isotropic average ½∫ β sin α dα of the box is (a² + 2aL)/m exactly
    with the kink declared; bad kinks are a ValueError naming them."""
    w, L, m = BOX
    osc = _from_alpha_max(*(np.full(len(BATCH), v) for v in (1.0, 1e-3, 1e-3, 1e-5)))  # BATCH's shape
    mean = np.asarray(_averages(ExactBallistic(_box, kinks=(np.pi / 2,)), osc)[0])[0]
    assert mean == pytest.approx((w**2 + 2 * w * L) / m, rel=1e-14)
    for bad in [(0.0,), (np.pi,), (-1.0,), (np.nan,), (np.inf,), ("a",), ((1.0, 2.0), (3.0,))]:
        with pytest.raises(ValueError, match="ExactBallistic: kinks must be"):
            ExactBallistic(_box, kinks=bad)
    with pytest.raises(ValueError, match="^kinks must be"):
        osc.mean_value(_box, (4.0,))
    model = ExactBallistic(_box, kinks=[2.0, np.pi / 2, 2.0])
    assert model.kinks == (np.pi / 2, 2.0) and model.describe()["kinks"] == [np.pi / 2, 2.0]
    assert "kinks" not in ExactBallistic(_box).describe()
