"""The single-track (bicycle) handling model with Pacejka's magic formula."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._misc import is_traced
from .._model import AbstractModel
from ._roll_yaw import AbstractSteering, ConstantSteer


def magic_formula(alpha: Float[ArrayLike, "..."], b, c, d, e) -> Float[Array, "..."]:
    """Pacejka's magic formula `D sin(C atan(B alpha - E (B alpha - atan(B
    alpha))))` (Pacejka 2012, eq 4.49, without shifts): slope `B C D` at the
    origin, peak `D` (for `C > 1`), asymptote `D sin(C pi / 2)` (for `E < 1`)."""
    x = b * jnp.asarray(alpha, float)
    return d * jnp.sin(c * jnp.arctan(x - e * (x - jnp.arctan(x))))


class Bicycle(AbstractModel):
    """A single-track vehicle at constant forward speed `u` (m/s), steered at the
    front by `steering(t)`:

        m (vy' + u r) = Fyf cos(delta) + Fyr
        iz r'         = a Fyf cos(delta) - b Fyr

    with the axles' lateral forces `Fy(alpha)` of the slip angles `alpha_f =
    delta - atan((vy + a r) / u)`, `alpha_r = -atan((vy - b r) / u)`. State
    `[vy, r, psi, x, y]`: lateral velocity (m/s, left positive), yaw rate
    (rad/s, counter-clockwise), heading and the position in the ground frame.

    `tyre="magic"` (static, default) gives each axle Pacejka's magic formula
    with `D = mu Fz` (the axle's static load `m g b / L` or `m g a / L`),
    shape `C` and curvature `E`, and `B` from the cornering stiffness
    (`B = C_alpha / (C D)`); `tyre="linear"` gives `Fy = C_alpha alpha`, whose
    steady yaw-rate gain is `u / (L + K u^2)` with the understeer gradient `K =
    (m / L) (b / Cf - a / Cr)`. Defaults: m = 1500 kg, iz = 2500 kg m^2, a =
    1.2 m, b = 1.5 m, cf = 80 kN/rad, cr = 100 kN/rad (understeering), u = 20
    m/s, mu = 1, C = 1.3 (the usual lateral shape factor), E = -1.
    """

    steering: AbstractSteering = ConstantSteer(0.02)
    u: float | Array = 20.0
    m: float | Array = 1500.0
    iz: float | Array = 2500.0
    a: float | Array = 1.2
    b: float | Array = 1.5
    cf: float | Array = 80e3
    cr: float | Array = 100e3
    mu: float | Array = 1.0
    shape: float | Array = 1.3
    curvature: float | Array = -1.0
    tyre: str = eqx.field(default="magic", static=True)

    state_names = ("vy", "r", "psi", "x", "y")

    def __check_init__(self):
        if self.tyre not in ("magic", "linear"):
            raise ValueError(f"`tyre` must be 'magic' or 'linear', got {self.tyre!r}")
        for name in ("u", "m", "iz", "a", "b", "cf", "cr", "mu"):
            value = getattr(self, name)
            if not is_traced(value) and not np.all(np.asarray(value, float) > 0):
                raise ValueError(f"`{name}` must be positive, got {value!r}")

    @property
    def understeer_gradient(self):
        """`K = (m / L) (b / Cf - a / Cr)` (rad s^2 / m), of the linear tyres."""
        length = self.a + self.b
        return self.m / length * (self.b / self.cf - self.a / self.cr)

    def yaw_rate_gain(self):
        """The steady yaw-rate gain `r / delta = u / (L + K u^2)` (1/s) of the
        linear tyres (the magic formula's at small slip)."""
        return self.u / (self.a + self.b + self.understeer_gradient * self.u**2)

    def axle_forces(self, t, y: Float[Array, " 5"]):
        """`(Fyf, Fyr)`, the front and rear lateral forces (N)."""
        vy, r = y[0], y[1]
        delta = self.steering(t)
        alpha_f = delta - jnp.arctan((vy + self.a * r) / self.u)
        alpha_r = -jnp.arctan((vy - self.b * r) / self.u)
        if self.tyre == "linear":
            return self.cf * alpha_f, self.cr * alpha_r
        load = self.m * 9.81 / (self.a + self.b)
        forces = []
        for alpha, stiffness, share in (
            (alpha_f, self.cf, self.b),
            (alpha_r, self.cr, self.a),
        ):
            d = self.mu * load * share
            b = stiffness / (self.shape * d)
            forces.append(magic_formula(alpha, b, self.shape, d, self.curvature))
        return tuple(forces)

    def lateral_acceleration(self, t, y: Float[Array, " 5"]) -> Float[Array, ""]:
        """`vy' + u r` (m/s^2), the lateral acceleration of the centre of mass."""
        return self.vector_field(t, y)[0] + self.u * y[1]

    def vector_field(self, t, y):
        vy, r, psi = y[0], y[1], y[2]
        front, rear = self.axle_forces(t, y)
        steer = jnp.cos(self.steering(t))
        return jnp.stack(
            [
                (front * steer + rear) / self.m - self.u * r,
                (self.a * front * steer - self.b * rear) / self.iz,
                r,
                self.u * jnp.cos(psi) - vy * jnp.sin(psi),
                self.u * jnp.sin(psi) + vy * jnp.cos(psi),
            ]
        )

    def initial_state(self):
        return jnp.zeros(5, float)
