"""The full model (rigid body on its orbit) against independent references.

- the article's limit (no flow rotation, no gravity gradient) equals the closed form;
- the Jacobi integral is conserved with flow rotation, gravity gradient and Jy ≠ Jz;
- a pure gravity-gradient pitch libration has its analytic frequency;
- α(t) and the state against scipy's DOP853 on a separately written formulation: attitude
  quaternion in inertial axes, the orbital frame given explicitly as functions of time;
- frames of the separation rates, ψ0 draws, forward-mode derivatives against central differences.
"""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

import nanosat_jax as nj
from nanosat_jax import full_model as fm
from nanosat_jax import monte_carlo, rigid_body
from nanosat_jax.orbit import orbital_rate
from nanosat_jax.presets import samsat_qb50_like

SAT = samsat_qb50_like()
ATM = nj.USSA76()


def _states(sigma_deg, n, key=1, **kw):
    sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(sigma_deg)), **kw)
    return monte_carlo.sample_block(sampler, jax.random.key(key), 0, n)


_article = jax.jit(lambda st, H: fm.separation_outputs(SAT, st, H, ATM, None, fm.FullModel.article(10.0, step=0.1)))
_closed = jax.jit(lambda st, H: monte_carlo.separation_outputs(SAT, st, H, ATM))
_period = jax.jit(lambda st, H: monte_carlo.oscillation_at_separation(SAT, st, H, ATM).period)


def test_article_limit_equals_closed_form():
    """n = 0, no gravity gradient: α_max over 10 orbital periods is the closed form's (≤ 1e-8 rad),
    the osculating constants at the end reproduce it, and β̄ over the horizon is the period mean
    to within the partial period: |β̄_t − β̄_T| ≤ (β_max − β_min) T / t1."""
    H = 320e3
    st = _states(0.1, 48)
    full, cf = _article(st, H), _closed(st, H)
    np.testing.assert_allclose(full["alpha_max"], cf["alpha_max"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(full["osculating_alpha_max"], cf["alpha_max"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(full["alpha_min"], cf["alpha_min"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(full["R"], cf["R"], rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(full["G"], cf["G"], rtol=1e-8, atol=1e-14)
    t1 = float(fm.horizon(H, 10.0))
    coeffs = np.asarray(SAT.ballistic_coeffs)
    c = np.linspace(-1, 1, 2001)
    beta_range = np.ptp(np.polyval(coeffs[::-1], c))
    bound = beta_range * np.asarray(_period(st, H)) / t1
    finite = np.isfinite(bound) & np.asarray(cf["stabilized"])
    assert finite.sum() > 30
    assert np.all(np.abs(np.asarray(full["beta_bar"]) - np.asarray(cf["beta_bar"]))[finite] <= bound[finite])
    assert np.max(np.abs(full["jacobi_drift"])) < 1e-12


@jax.jit(static_argnames="step")
def _integrate(model, y0, t1, step):
    """The `Trajectory` of one state with β = 0; model and horizon traced."""
    return fm.integrate(model, y0, t1, lambda e_V: jnp.zeros(()), step)


def _integrate_one(model, y0, t1, step=0.1):
    """`_integrate` with every leaf a float64 array: one compilation per model structure."""
    as_array = lambda x: jnp.asarray(x, jnp.float64)
    return _integrate(jax.tree.map(as_array, model), tuple(map(as_array, y0)), as_array(t1), step)


@pytest.mark.parametrize("delta", [0.0, 0.2])
def test_gravity_gradient_pitch_frequency(delta):
    """a = 0, x (least inertia) near the zenith, body y along the orbit normal: the pitch angle
    librates at n √(3 (Jz − Jx)/Jy) (small amplitude; here Jy = 1 + δ, Jz = 1 − δ per Jn)."""
    n, iota, theta0 = 1.1e-3, 0.3, 1e-3
    c, s = np.cos(theta0), np.sin(theta0)
    e_R = np.array([c, 0.0, -s])  # x tilted by θ0 from the zenith in the x–z plane
    e_V = np.array([s, 0.0, c])
    assert np.allclose(np.cross(e_R, e_V), [0.0, -1.0, 0.0])  # e_N = −y
    omega = np.array([0.0, -n, 0.0])  # at rest in the orbital frame
    model = rigid_body.RigidBodyModel(0.0, iota, n, True, delta)
    omega_p = n * np.sqrt(3 * (1 - delta - iota) / (1 + delta))
    pitch = lambda traj: np.arctan2(-float(traj.final[2][2]), float(traj.final[2][0]))
    half = _integrate_one(model, tuple(map(jnp.asarray, (omega, e_V, e_R))), np.pi / omega_p)
    full = _integrate_one(model, tuple(map(jnp.asarray, (omega, e_V, e_R))), 2 * np.pi / omega_p)
    # Amplitude correction of the period is O(θ0²) ~ 1e-7 relative.
    np.testing.assert_allclose(pitch(half), -theta0, rtol=1e-5)
    np.testing.assert_allclose(pitch(full), theta0, rtol=1e-5)
    # α swings about 90° by the pitch amplitude.
    np.testing.assert_allclose(float(full.alpha_max) - np.pi / 2, theta0, rtol=1e-5)


def _quaternion_reference(model, y0, t1, ts):
    """The same physics written independently: attitude quaternion body → inertial, the orbit in
    the inertial x–y plane, e_R = (cos nt, sin nt, 0), e_V = (−sin nt, cos nt, 0), e_N = z."""
    a, n = float(model.a), float(model.orbital_rate)
    J = np.array([float(model.inertia_ratio), 1 + float(model.asymmetry), 1 - float(model.asymmetry)])
    omega0, e_V0, e_R0 = (np.asarray(v, float) for v in y0)
    M_body = np.column_stack([e_R0, e_V0, np.cross(e_R0, e_V0)])
    M_inertial = np.eye(3)[:, [0, 1, 2]]  # e_R(0) = x, e_V(0) = y, e_N = z
    q0 = Rotation.from_matrix(M_inertial @ M_body.T).as_quat()  # scalar-last (x, y, z, w)

    def frame(t):
        return np.array([np.cos(n * t), np.sin(n * t), 0.0]), np.array([-np.sin(n * t), np.cos(n * t), 0.0])

    def rhs(t, y):
        q, w = y[:4] / np.linalg.norm(y[:4]), y[4:]
        C = Rotation.from_quat(q).as_matrix()
        eR_in, eV_in = frame(t)
        eV, eR = C.T @ eV_in, C.T @ eR_in
        torque = -a * np.cross([1.0, 0.0, 0.0], eV) + 3 * n**2 * np.cross(eR, J * eR)
        w_dot = (np.cross(J * w, w) + torque) / J
        x, y_, z, s = q
        # q̇ = ½ q ⊗ (ω, 0) for a scalar-last quaternion.
        q_dot = 0.5 * np.array([
            s * w[0] + y_ * w[2] - z * w[1],
            s * w[1] + z * w[0] - x * w[2],
            s * w[2] + x * w[1] - y_ * w[0],
            -x * w[0] - y_ * w[1] - z * w[2],
        ])
        return np.concatenate([q_dot, w_dot])

    sol = solve_ivp(rhs, (0, t1), np.concatenate([q0, omega0]), method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True)

    def alpha(t):
        y = sol.sol(t)
        C = Rotation.from_quat(y[:4] / np.linalg.norm(y[:4])).as_matrix()
        return np.arccos(np.clip((C.T @ frame(t)[1])[0], -1, 1))

    return sol, alpha, frame


def test_against_quaternion_formulation():
    """α(t), α_max over the horizon and the final state against scipy on the quaternion form."""
    H = 380e3
    model = rigid_body.RigidBodyModel(SAT.restoring_coefficient(H, ATM), SAT.Jx / SAT.Jn, orbital_rate(H), True, 0.15)
    st = _states(0.1, 3, key=7)
    omega, e_V, e_R = st.rigid_body_state(model.orbital_rate)
    t1 = float(fm.horizon(H, 2.0))
    for i in range(3):
        y0 = (omega[i], e_V[i], e_R[i])
        traj = _integrate_one(model, y0, t1, step=0.1)
        sol, alpha, frame = _quaternion_reference(model, y0, t1, None)
        ts = np.linspace(0, t1, 20001)
        al = np.array([alpha(t) for t in ts])
        j = int(np.argmax(al))
        lo, hi = ts[max(j - 1, 0)], ts[min(j + 1, ts.size - 1)]
        best = minimize_scalar(lambda t: -alpha(t), bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
        np.testing.assert_allclose(float(traj.alpha_max), max(-best.fun, al.max()), atol=1e-7)
        # The final state: body components of the orbital frame and the body rates.
        y1 = sol.sol(t1)
        C = Rotation.from_quat(y1[:4] / np.linalg.norm(y1[:4])).as_matrix()
        eR_in, eV_in = frame(t1)
        np.testing.assert_allclose(np.asarray(traj.final[1]), C.T @ eV_in, atol=1e-8)
        np.testing.assert_allclose(np.asarray(traj.final[2]), C.T @ eR_in, atol=1e-8)
        np.testing.assert_allclose(np.asarray(traj.final[0]), y1[4:], atol=1e-11)


_ORDER_MODEL = fm.FullModel(orbits=1.0, step=0.5)


@jax.jit(static_argnames="lanes")
def _run_table(states, lanes):
    """Every number `run` returns per trajectory, one row each (α extremes, β̄, final state, steps)."""
    traj = fm.run(SAT, states, 320e3, ATM, None, _ORDER_MODEL, lanes=lanes)[0]
    cols = [traj.alpha_max, traj.alpha_min, traj.beta_bar, traj.steps]
    return jnp.concatenate([jnp.stack(cols, axis=1), *traj.final], axis=1)


def _take(states, index):
    """The states at ``index``, as numpy arrays (no eager gather to compile per batch shape)."""
    return jax.tree.map(lambda x: np.asarray(x)[np.asarray(index)], states)


@pytest.mark.parametrize("sigma_deg, key", [(0.2, 4), (0.2, 1), (0.5, 3)])
def test_trajectory_numbers_do_not_depend_on_batch_order_or_blocks(sigma_deg, key):
    """`run` sorts by step count and integrates in blocks: a trajectory's numbers are bit for bit
    the same in any order, any block size, alone or in batches of two and three (one block of two
    lanes; a full block and a padded one). Several draws: where the code's last bits follow the
    batch shape, some states show it and others do not (those of key 4 never did)."""
    st = _states(sigma_deg, 24, key=key)
    full = np.asarray(_run_table(st, lanes=8))
    assert np.unique(full[:, 3]).size > 8  # the step counts differ: sorting moves trajectories
    rng = np.random.default_rng(key)
    perm = rng.permutation(24)
    np.testing.assert_array_equal(np.asarray(_run_table(_take(st, perm), lanes=5)), full[perm])
    for size, lanes in ((2, 8), (3, 2)):  # every trajectory once in a batch of each size
        for index in rng.permutation(24).reshape(-1, size):
            np.testing.assert_array_equal(np.asarray(_run_table(_take(st, index), lanes=lanes)), full[index],
                                          err_msg=str(index))
    for i in range(24):  # alone (a batch of one compiles its constants differently)
        np.testing.assert_array_equal(np.asarray(_run_table(_take(st, [i]), lanes=8)), full[[i]], err_msg=str(i))


def test_trajectory_numbers_do_not_depend_on_the_device_count(tmp_path):
    """On several host devices `run` splits the batch across them (each sorts its share): the same
    bits as on this process's devices."""
    count = len(jax.devices()) + 1
    script = textwrap.dedent(
        """
        import sys, jax, numpy as np
        sys.path.insert(0, sys.argv[2])
        import test_full_model as t
        np.save(sys.argv[1], np.asarray(t._run_table(t._states(0.2, 24, key=4), lanes=8)))
        print(len(jax.devices()))
        """
    )
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={count}"}
    path = tmp_path / "split.npy"
    done = subprocess.run([sys.executable, "-c", script, str(path), os.path.dirname(__file__)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == str(count)
    np.testing.assert_array_equal(np.load(path), np.asarray(_run_table(_states(0.2, 24, key=4), lanes=8)))


def test_run_lanes_is_validated():
    with pytest.raises(ValueError, match="lanes"):
        fm.run(SAT, _states(0.1, 4), 320e3, ATM, None, _ORDER_MODEL, lanes=1)


def test_jacobi_integral_conserved_with_orbit_effects():
    """Flow rotation, gravity gradient and Jy ≠ Jz: C is conserved (relative 1e-10 over 10 orbits
    at step 0.35 rad), and at the default step its drift stays within the 8th-order scaling of that."""
    states = _states(0.2, 16)
    for step, bound in ((0.35, 1e-10), (fm.DEFAULT_STEP, 1e-10 * (fm.DEFAULT_STEP / 0.35) ** 8)):
        model = fm.FullModel(orbits=10.0, asymmetry=0.3, step=step)
        out = jax.jit(lambda st: fm.separation_outputs(SAT, st, 380e3, ATM, None, model))(states)
        assert np.max(np.abs(out["jacobi_drift"])) < bound, step
        assert np.all(np.isfinite(out["alpha_max"])) and np.all(np.isfinite(out["beta_bar"]))


def test_rates_relative_to_the_orbital_frame():
    """A body at rest in the orbital frame with a principal axis along e_N and no torque keeps its
    angle of attack; the same numbers read as inertial rates see the flow turn at n."""
    n = float(orbital_rate(380e3))
    alpha0 = np.deg2rad(40.0)
    base = dict(omega=jnp.zeros((1, 3)), alpha0=jnp.full(1, alpha0), phi0=jnp.zeros(1), psi0=jnp.zeros(1))
    free = rigid_body.RigidBodyModel(0.0, 0.3, n, False)
    t1 = 0.5 / n  # the flow turns by 0.5 rad
    for frame, expected in (("orbital", alpha0), ("inertial", None)):
        st = nj.sampling.SeparationStates(**base, frame=frame)
        y0 = tuple(v[0] for v in st.rigid_body_state(n))
        # φ0 = 0, ψ0 = 0: e_N = e_R × e_V lies along body ±y, a principal axis.
        assert abs(abs(float(jnp.cross(y0[2], y0[1])[1])) - 1) < 1e-14
        traj = _integrate_one(free, y0, t1)
        alpha1 = float(rigid_body.angle_of_attack(traj.final[1]))
        if expected is not None:
            np.testing.assert_allclose([alpha1, float(traj.alpha_max)], [alpha0, alpha0], atol=1e-12)
        else:
            # Inertially at rest, the flow turns at n in the plane of x and e_V.
            assert abs(abs(alpha1 - alpha0) - 0.5) < 1e-10


def test_inertial_states_give_the_closed_form_of_their_relative_rates():
    st = _states(0.1, 48)  # the draws of `test_article_limit_equals_closed_form`: one compiled `_closed`
    n = orbital_rate(380e3)
    omega, e_V, e_R = st.rigid_body_state(n)  # absolute rates of the orbital-frame draws
    inertial = nj.sampling.SeparationStates(omega, st.alpha0, st.phi0, st.psi0, frame="inertial")
    a, b = _closed(st, 380e3), _closed(inertial, 380e3)
    np.testing.assert_allclose(a["alpha_max"], b["alpha_max"], atol=1e-12)


def test_psi0_draws_are_uniform_and_leave_the_other_draws_alone():
    sampler = nj.SeparationSampler(nj.NormalRates.article(1e-3))
    key = jax.random.key(3)
    st = sampler.sample(key, 4000)
    assert stats.kstest(np.asarray(st.psi0) / (2 * np.pi), "uniform").pvalue > 1e-3
    # The rates, α0 and φ0 are the draws of split(key, 3), as before ψ0 existed.
    k_rates, _, k_phi = jax.random.split(key, 3)
    np.testing.assert_array_equal(st.omega, jnp.array([1e-3 / 3, 1e-3, 1e-3]) * jax.random.normal(k_rates, (4000, 3)))
    np.testing.assert_array_equal(st.phi0, jax.random.uniform(k_phi, (4000,), maxval=2 * jnp.pi))
    again = sampler.sample(key, 4000)
    np.testing.assert_array_equal(st.psi0, again.psi0)
    fixed = nj.SeparationSampler(nj.NormalRates.article(1e-3), psi0=0.5).sample(key, 4000)  # the shapes compiled above
    np.testing.assert_array_equal(fixed.psi0, 0.5)


def test_forward_derivative_against_central_differences():
    """d α_max / d m0 and d β̄ / d m0 of the full model by jvp against central differences."""
    st = _states(0.1, 4, key=11)
    model = fm.FullModel(orbits=2.0, step=0.1)

    def outputs(m0):
        sat = nj.Satellite(SAT.mass, SAT.Jx, SAT.Jn, SAT.S, SAT.l, m0, SAT.ballistic_coeffs)
        out = fm.separation_outputs(sat, st, 380e3, ATM, None, model)
        return jnp.stack([out["alpha_max"], out["beta_bar"]])

    # One program gives the values (for the differences) and the tangent.
    jvp = jax.jit(lambda m: jax.jvp(outputs, (m,), (jnp.ones(()),)))
    m0 = float(SAT.m0)
    _, tangent = jvp(jnp.asarray(m0))
    h = 1e-4 * abs(m0)
    fd = (jvp(jnp.asarray(m0 + h))[0] - jvp(jnp.asarray(m0 - h))[0]) / (2 * h)
    np.testing.assert_allclose(tangent, fd, rtol=2e-4, atol=1e-7)


def test_descent_handover_in_the_article_limit():
    """Without orbit effects R, G, E are conserved: the descent from the full model's osculating
    state equals the descent from the closed form at separation."""
    sampler = nj.SeparationSampler(nj.NormalRates.article(np.deg2rad(0.05)))
    kw = dict(n=16, H0=330e3, H_end=290e3, dH=10e3, report_heights=(330e3, 290e3), progress=False)
    key = jax.random.key(5)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the closed form at 330 km is below MIN_RATIO
        closed = nj.descent_study(SAT, sampler, key, **kw)
    full = nj.descent_study(SAT, sampler, key, model=fm.FullModel.article(3.0, step=0.1), **kw)
    np.testing.assert_allclose(full.samples["alpha_max"], closed.samples["alpha_max"], atol=1e-8)
    np.testing.assert_allclose(full.samples["full_alpha_max"], closed.samples["alpha_max"][:, 0], atol=1e-8)
    assert full.provenance["inputs"]["model"]["handover"].startswith("osculating")


@pytest.mark.parametrize(
    "kwargs, field",
    [({"orbits": 0.0}, "orbits"), ({"orbits": float("nan")}, "orbits"), ({"asymmetry": 1.0}, "asymmetry"),
     ({"step": 0.0}, "step"), ({"orbit_rotation": False}, "gravity_gradient")],
)
def test_full_model_options_are_validated(kwargs, field):
    with pytest.raises(ValueError, match=field):
        fm.FullModel(**kwargs)


def test_unknown_model_name_is_an_error():
    sampler = nj.SeparationSampler(nj.NormalRates.article(1e-3))
    with pytest.raises(ValueError, match="model"):
        nj.separation_study(SAT, sampler, jax.random.key(0), n=8, H=250e3, model="fast", progress=False)
