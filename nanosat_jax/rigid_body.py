"""Non-singular rigid-body reference model: the motion eq. (1) reduces, and where it stops holding.

State, all in body axes: ω (absolute angular velocity, rad/s), e_V (unit flow/velocity direction)
and e_R (unit radial direction, zenith). With e_N = e_R × e_V the orbit normal, the orbital frame
rotates inertially at n e_N, so any of its vectors v obeys dv/dt|body = (n e_N − ω) × v. Euler's
equations, divided by Jn (inertia diag(Jx, Jn, Jn) = Jn diag(ι, 1, 1), ι = Jx/Jn):

    diag(ι,1,1) ω̇ = (diag(ι,1,1) ω) × ω − a (e_x × e_V) + 3 n² e_R × (diag(ι,1,1) e_R)

The aerodynamic term is the restoring moment m0 q S l sin α (a = m0 q S l / Jn < 0), which turns
e_x towards e_V; the last term is the gravity-gradient torque. With n = 0 and no gravity gradient
this is exactly the model behind eq. (1): R = ι ωx, G = (diag(ι,1,1) ω)·e_V and
E = (ωy² + ωz² + R²)/2 + a e_Vx are conserved. Nothing here divides by sin α.
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .orbit import orbital_rate


class RigidBodyModel(eqx.Module):
    """Parameters of the rigid-body reference model.

    Attributes:
        a: aerodynamic coefficient a = m0 q S l / Jn, s⁻² (negative when stable).
        inertia_ratio: ι = Jx / Jn (0 < ι ≤ 2).
        orbital_rate: n, rad/s, rotation rate of the flow direction (0: the article's model).
        gravity_gradient: include the gravity-gradient torque (requires orbital_rate).
    """

    a: Float[ArrayLike, ""]
    inertia_ratio: Float[ArrayLike, ""]
    orbital_rate: Float[ArrayLike, ""] = 0.0
    gravity_gradient: bool = eqx.field(static=True, default=False)

    @classmethod
    def from_satellite(cls, satellite, H, atmosphere, orbit: bool = False) -> "RigidBodyModel":
        """The model of ``satellite`` at altitude H (m); ``orbit=True`` adds n(H) and gravity gradient."""
        return cls(
            a=satellite.restoring_coefficient(H, atmosphere),
            inertia_ratio=satellite.Jx / satellite.Jn,
            orbital_rate=orbital_rate(H) if orbit else 0.0,
            gravity_gradient=orbit,
        )

    def vector_field(self, t, y, args=None):
        """d(ω, e_V, e_R)/dt for the state tuple y = (ω, e_V, e_R), each shape (3,)."""
        del t, args
        omega, e_V, e_R = y
        inertia = jnp.array([self.inertia_ratio, 1.0, 1.0])
        e_x = jnp.array([1.0, 0.0, 0.0])
        torque = -self.a * jnp.cross(e_x, e_V)
        if self.gravity_gradient:
            torque = torque + 3.0 * self.orbital_rate**2 * jnp.cross(e_R, inertia * e_R)
        omega_dot = (jnp.cross(inertia * omega, omega) + torque) / inertia
        frame_rate = self.orbital_rate * jnp.cross(e_R, e_V) - omega
        return omega_dot, jnp.cross(frame_rate, e_V), jnp.cross(frame_rate, e_R)


def initial_state(
    omega: Float[ArrayLike, "3"], alpha0, phi0, psi0=0.0
) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, "3"]]:
    """State (ω, e_V, e_R) at separation from body rates ω (rad/s), α0 and φ0 (rad).

    e_V = (cos α0, −sin α0 sin φ0, sin α0 cos φ0); e_R is the unit vector perpendicular to e_V at
    angle ψ0 (rad) about e_V from the direction of −∂e_V/∂α (it only matters with orbit effects).
    """
    ca, sa, cp, sp = jnp.cos(alpha0), jnp.sin(alpha0), jnp.cos(phi0), jnp.sin(phi0)
    e_V = jnp.stack([ca, -sa * sp, sa * cp])
    u = -jnp.stack([-sa, -ca * sp, ca * cp])
    w = jnp.cross(e_V, u)
    e_R = jnp.cos(psi0) * u + jnp.sin(psi0) * w
    return jnp.asarray(omega, dtype=jnp.float64), e_V, e_R


def angle_of_attack(e_V: Float[ArrayLike, "... 3"]) -> Float[Array, "..."]:
    """Angle of attack α ∈ [0, π] between the body x axis and e_V, rad (accurate near 0 and π)."""
    e_V = jnp.asarray(e_V)
    return jnp.arctan2(jnp.hypot(e_V[..., 1], e_V[..., 2]), e_V[..., 0])


def invariants(model: RigidBodyModel, y) -> tuple[Array, Array, Array]:
    """(R, G, E) of the reduced motion evaluated on a rigid-body state (conserved when n = 0)."""
    omega, e_V, _ = y
    R = model.inertia_ratio * omega[..., 0]
    G = R * e_V[..., 0] + omega[..., 1] * e_V[..., 1] + omega[..., 2] * e_V[..., 2]
    E = 0.5 * (omega[..., 1] ** 2 + omega[..., 2] ** 2 + R**2) + model.a * e_V[..., 0]
    return R, G, E
