"""The full rigid-body model: the motion eq. (1) reduces to, and where it stops holding.

State, all in body axes: ω (absolute angular velocity, rad/s), e_V (unit flow/velocity direction)
and e_R (unit radial direction, zenith). With e_N = e_R × e_V the orbit normal, the orbital frame
rotates inertially at n e_N, so any of its vectors v obeys dv/dt|body = (n e_N − ω) × v. Euler's
equations divided by the mean transverse inertia Jn, with J = diag(Jx, Jy, Jz)/Jn = diag(ι, 1 + δ,
1 − δ):

    J ω̇ = (J ω) × ω − a (e_x × e_V) + 3 n² e_R × (J e_R)

The aerodynamic term is the restoring moment m0 q S l sin α (a = m0 q S l / Jn < 0), which turns
e_x towards e_V; the last term is the gravity-gradient torque. With a moment model (``moment``, an
`aero.MomentField` fitted to the panel model) the aerodynamic term is instead the full body-axes
moment q S_g l_g c_M(e_V) / Jn = a k c_M(e_V), k = S_g l_g / (m0 S l) (``moment_scale``), with
every component and every φ-dependence of a body that is not axisymmetric. With n = 0, δ = 0 and no gravity
gradient this is exactly the model behind eq. (1): R = ι ωx, G = (J ω)·e_V and
E = (ωy² + ωz² + R²)/2 + a e_Vx are conserved. With the orbit the torques are fixed in the
uniformly rotating orbital frame, so the Jacobi integral C = ½ ω·Jω − n e_N·Jω + U(e_V, e_R) is
conserved instead (`jacobi_integral`), as long as every torque derives from a potential: the
m0 sin α moment and gravity gradient do; of a panel moment only the part e_V × ∇U does. Its
swirl part (the roll moment of twisted feathers, the φ-dependent pitch of a box) does net work
around closed paths of e_V, and C changes by that work. Nothing here divides by sin α.

Frames of the separation rates: a deployer riding the orbit imparts rates relative to the orbital
frame, ω_rel; the absolute rate is ω = ω_rel + n e_N (`absolute_rates`).
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._xla_cpu import cross, uncontracted
from .aero import MomentField
from .atmosphere import Atmosphere
from .orbit import orbital_rate
from .satellite import Satellite

__all__ = [
    "RigidBodyModel",
    "absolute_rates",
    "angle_of_attack",
    "initial_state",
    "invariants",
    "jacobi_integral",
    "moment_scale_of",
    "osculating_state",
    "relative_rates",
]

_E_X = (1.0, 0.0, 0.0)

_Components = tuple[Float[ArrayLike, "..."], Float[ArrayLike, "..."], Float[ArrayLike, "..."]] | Float[ArrayLike, "3 ..."]
"""A 3-vector given by components: three scalars (or equal-shape batches), or an array of leading axis 3."""

_Derivatives = tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]
"""Time derivatives of the three components of a 3-vector."""


class RigidBodyModel(eqx.Module):
    """Parameters of the rigid-body model (per unit mean transverse inertia Jn).

    Attributes:
        a: aerodynamic coefficient a = m0 q S l / Jn, s⁻² (negative when stable).
        inertia_ratio: ι = Jx / Jn (0 < ι ≤ 2).
        orbital_rate: n, rad/s, rotation rate of the orbital frame (0: the article's model).
        gravity_gradient: include the gravity-gradient torque (needs orbital_rate).
        asymmetry: δ = (Jy − Jz)/(Jy + Jz), so Jy = Jn (1 + δ), Jz = Jn (1 − δ); 0 for the
            article's axisymmetric body.
        moment: None for the axisymmetric moment m0 sin α, i.e. the torque −a (e_x × e_V) per Jn;
            or an `aero.MomentField` c_M(e_V) (relative to q S_g l_g of its geometry): the
            torque per Jn is then a · moment_scale · c_M(e_V). Only its potential part keeps the
            Jacobi integral conserved (`jacobi_integral`).
        moment_scale: k = S_g l_g / (m0 S l), dimensionless, with m0, S, l those that define
            ``a``; 1/m0 when the field and a come from the same geometry. So a k = q S_g l_g / Jn
            and ``a`` alone carries the dynamic pressure (a per-sample density rescales both
            moment models alike).
    """

    a: Float[ArrayLike, ""]
    inertia_ratio: Float[ArrayLike, ""]
    orbital_rate: Float[ArrayLike, ""] = 0.0
    gravity_gradient: bool = eqx.field(static=True, default=False)
    asymmetry: Float[ArrayLike, ""] = 0.0
    moment: MomentField | None = None
    moment_scale: Float[ArrayLike, ""] = 1.0

    @classmethod
    def from_satellite(
        cls,
        satellite: Satellite,
        H: Float[ArrayLike, ""],
        atmosphere: Atmosphere,
        orbit: bool = False,
        asymmetry: Float[ArrayLike, ""] = 0.0,
        moment: MomentField | None = None,
    ) -> "RigidBodyModel":
        """The model of ``satellite`` at altitude H (m); ``orbit=True`` adds n(H) and gravity gradient;
        ``moment``: a panel `aero.MomentField` instead of m0 sin α (`moment_scale_of`)."""
        return cls(
            a=satellite.restoring_coefficient(H, atmosphere),
            inertia_ratio=satellite.Jx / satellite.Jn,
            orbital_rate=orbital_rate(H) if orbit else 0.0,
            gravity_gradient=orbit,
            asymmetry=asymmetry,
            moment=moment,
            moment_scale=1.0 if moment is None else moment_scale_of(moment, satellite),
        )

    @property
    def inertia(self) -> Float[Array, "3"]:
        """diag(Jx, Jy, Jz)/Jn, dimensionless."""
        d = jnp.asarray(self.asymmetry, dtype=jnp.float64)
        return jnp.stack([jnp.asarray(self.inertia_ratio, dtype=jnp.float64) + 0.0 * d, 1.0 + d, 1.0 - d])

    def components(
        self, omega: _Components, e_V: _Components, e_R: _Components
    ) -> tuple[_Derivatives, _Derivatives, _Derivatives]:
        """d(ω, e_V, e_R)/dt written component by component (tuples of three scalars each).

        ω: absolute rates, rad/s; e_V, e_R: unit vectors; all in body axes, each given as its three
        components (scalars or batches of one shape, or an array of leading axis 3). Returns
        (ω̇ in rad/s², ė_V in 1/s, ė_R in 1/s), each a tuple of three components.

        The scalar form vectorizes over a batch without the gathers of 3-vector cross products;
        `vector_field` is the same map on (3,) arrays.
        """
        wx, wy, wz = omega
        vx, vy, vz = e_V
        rx, ry, rz = e_R
        Jx, Jy, Jz = self.inertia
        a, n = self.a, self.orbital_rate
        if self.moment is None:
            # (J ω) × ω and the aerodynamic torque −a (e_x × e_V) = (0, a e_Vz, −a e_Vy).
            tx = (Jy - Jz) * wy * wz
            ty = (Jz - Jx) * wz * wx + a * vz
            tz = (Jx - Jy) * wx * wy - a * vy
        else:
            k = a * self.moment_scale
            mx, my, mz = self.moment.components(vx, vy, vz)
            tx = (Jy - Jz) * wy * wz + k * mx
            ty = (Jz - Jx) * wz * wx + k * my
            tz = (Jx - Jy) * wx * wy + k * mz
        if self.gravity_gradient:
            g = 3.0 * n**2
            tx = tx + g * (Jz - Jy) * ry * rz
            ty = ty + g * (Jx - Jz) * rz * rx
            tz = tz + g * (Jy - Jx) * rx * ry
        # Frame rate relative to the body: n e_N − ω, e_N = e_R × e_V.
        px = n * (ry * vz - rz * vy) - wx
        py = n * (rz * vx - rx * vz) - wy
        pz = n * (rx * vy - ry * vx) - wz
        cross = lambda x, y, z: (py * z - pz * y, pz * x - px * z, px * y - py * x)
        return (tx / Jx, ty / Jy, tz / Jz), cross(vx, vy, vz), cross(rx, ry, rz)

    def vector_field(
        self,
        t: Float[ArrayLike, ""],
        y: tuple[Float[ArrayLike, "3"], Float[ArrayLike, "3"], Float[ArrayLike, "3"]],
        args: object = None,
    ) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, "3"]]:
        """d(ω, e_V, e_R)/dt (rad/s², 1/s, 1/s) for the state tuple y = (ω, e_V, e_R), each shape
        (3,): absolute rates in rad/s and unit vectors, body axes. ``t`` (s) and ``args`` are
        unused (diffrax's signature; the field is autonomous)."""
        del t, args
        return tuple(jnp.stack(c) for c in self.components(*(tuple(v) for v in y)))


def initial_state(
    omega: Float[ArrayLike, "3"],
    alpha0: Float[ArrayLike, ""],
    phi0: Float[ArrayLike, ""],
    psi0: Float[ArrayLike, ""] = 0.0,
) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, "3"]]:
    """State (ω, e_V, e_R) from body rates ω (rad/s), α0, φ0 and the zenith azimuth ψ0 (rad).

    e_V = (cos α0, −sin α0 sin φ0, sin α0 cos φ0); e_R is the unit vector perpendicular to e_V at
    angle ψ0 about e_V from u = −∂e_V/∂α (the direction of the body axis x projected on the plane
    normal to the flow), towards e_V × u. ω is returned as given: convert rates relative to the
    orbital frame with `absolute_rates` first.
    """
    ca, sa, cp, sp = jnp.cos(alpha0), jnp.sin(alpha0), jnp.cos(phi0), jnp.sin(phi0)
    e_V = jnp.stack([ca, -sa * sp, sa * cp])
    u = -jnp.stack([-sa, -ca * sp, ca * cp])
    # Products rounded before their sums (no FMA, `_xla_cpu.uncontracted`): a state's bits do not
    # depend on the batch it is computed in.
    cu, sw = uncontracted(jnp.cos(psi0) * u, jnp.sin(psi0) * cross(e_V, u))
    return jnp.asarray(omega, dtype=jnp.float64), e_V, cu + sw


def _frame_rate(e_V, e_R, n):
    # n e_N (rad/s), rounded before the sum with ω it enters (no FMA): the same bits in any batch.
    return uncontracted(jnp.asarray(n)[..., None] * cross(e_R, e_V))[0]


def absolute_rates(
    omega_rel: Float[ArrayLike, "... 3"], e_V: Float[ArrayLike, "... 3"], e_R: Float[ArrayLike, "... 3"], n: Float[ArrayLike, "..."]
) -> Float[Array, "... 3"]:
    """ω = ω_rel + n e_N (rad/s, body axes), e_N = e_R × e_V, from rates relative to the orbital frame."""
    return jnp.asarray(omega_rel) + _frame_rate(e_V, e_R, n)


def relative_rates(
    omega: Float[ArrayLike, "... 3"], e_V: Float[ArrayLike, "... 3"], e_R: Float[ArrayLike, "... 3"], n: Float[ArrayLike, "..."]
) -> Float[Array, "... 3"]:
    """ω_rel = ω − n e_N (rad/s, body axes): the inverse of `absolute_rates`."""
    return jnp.asarray(omega) - _frame_rate(e_V, e_R, n)


def angle_of_attack(e_V: Float[ArrayLike, "... 3"]) -> Float[Array, "..."]:
    """Angle of attack α ∈ [0, π] between the body x axis and e_V, rad (accurate near 0 and π)."""
    e_V = jnp.asarray(e_V)
    return jnp.arctan2(jnp.hypot(e_V[..., 1], e_V[..., 2]), e_V[..., 0])


def invariants(model: RigidBodyModel, y: tuple[Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"]]) -> tuple[Array, Array, Array]:
    """(R, G, E) of the reduced motion on a state with absolute rates (conserved when n = 0, δ = 0)."""
    omega, e_V, _ = y
    R = model.inertia_ratio * omega[..., 0]
    G = R * e_V[..., 0] + omega[..., 1] * e_V[..., 1] + omega[..., 2] * e_V[..., 2]
    E = 0.5 * (omega[..., 1] ** 2 + omega[..., 2] ** 2 + R**2) + model.a * e_V[..., 0]
    return R, G, E


def osculating_state(model: RigidBodyModel, y: tuple[Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"]]) -> tuple[Array, Array, Array, Array]:
    """(α, α̇, ω⊥, R) of the article's model seen from the orbital frame, rad and rad/s.

    The flow is fixed in the orbital frame, so the reduced motion is that of the rates relative to
    it: R = ι ω_rel,x, and with φ from e_V = (cos α, −sin α sin φ, sin α cos φ), α̇ and ω⊥ are the
    components of ω_rel along and across the plane of (e_x, e_V). Feed them to
    `Oscillation.from_initial_state(α, α̇, ω⊥, R, a)` to hand over to the closed form.
    """
    omega, e_V, e_R = y
    w = relative_rates(omega, e_V, e_R, model.orbital_rate)
    alpha = angle_of_attack(e_V)
    phi = jnp.arctan2(-e_V[..., 1], e_V[..., 2])
    c, s = jnp.cos(phi), jnp.sin(phi)
    alpha_dot = w[..., 1] * c + w[..., 2] * s
    omega_perp = -w[..., 1] * s + w[..., 2] * c
    return alpha, alpha_dot, omega_perp, model.inertia_ratio * w[..., 0]


def moment_scale_of(moment: MomentField, satellite: Satellite) -> Array:
    """k = S_g l_g / (m0 S l): the `RigidBodyModel.moment_scale` of a field on ``satellite``."""
    return moment.ref_area * moment.ref_length / (satellite.m0 * satellite.S * satellite.l)


def jacobi_integral(model: RigidBodyModel, y: tuple[Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"]]) -> Array:
    """C = ½ ω·Jω − n e_N·Jω + a U(e_V) + (3/2) n² e_R·J e_R, s⁻² (per Jn).

    U = e_Vx for the m0 sin α moment, U = k U_fit(e_V) for a panel `aero.MomentField` (its
    potential, k = ``moment_scale``). The torques a (e_V × ∇U) and gravity gradient derive from
    this potential, fixed in the orbital frame that turns uniformly at n, so C is conserved by
    the m0 sin α model (with or without orbit). With a panel moment it is conserved only when
    the field has no swirl or axial part (``swirl_rms`` = ``axial_rms`` = 0); otherwise
    dC/dt = a k (c_M − e_V × ∇U_fit)·(ω − n e_N), the power of the non-conservative part, and
    C drifts by its work (the roll moment of twisted feathers spins the body up without bound).
    """
    omega, e_V, e_R = y
    J = model.inertia
    e_N = jnp.cross(e_R, e_V)
    if model.moment is None:
        potential = model.a * e_V[..., 0]
    else:
        potential = model.a * model.moment_scale * model.moment.potential_at(e_V)
    C = 0.5 * jnp.sum(J * omega**2, -1) - model.orbital_rate * jnp.sum(e_N * J * omega, -1) + potential
    if model.gravity_gradient:
        C = C + 1.5 * model.orbital_rate**2 * jnp.sum(J * e_R**2, -1)
    return C
