"""The lateral / yaw / roll vehicle on uneven terrain of paper section 4.2
(eqs 35-45, Table 5)."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Real

from .._misc import is_traced
from .._model import AbstractModel
from ..terrain import AbstractTerrain, RollingTerrain


class AbstractSteering(eqx.Module):
    """A front-wheel steering angle `delta(t)` in radians (the input of eqs 35-36)."""

    @abc.abstractmethod
    def __call__(self, t: Real[ArrayLike, ""]) -> Float[Array, ""]:
        """Steering angle at time `t`."""


class ConstantSteer(AbstractSteering):
    """`delta(t) = angle` for all `t` (a steady turn; 0 drives straight ahead)."""

    angle: float | Array = 0.0

    def __call__(self, t):
        return jnp.asarray(self.angle, dtype=float) + 0.0 * t


class LaneChange(AbstractSteering):
    """One full sine period of steering:

        delta(t) = amplitude * sin(2 pi (t - start) / duration)

    for `start <= t <= start + duration`, and 0 otherwise: steer one way, then
    back the other, ending on the original heading (for a neutral vehicle),
    displaced sideways. `delta` is continuous, its rate jumps at both ends.
    """

    amplitude: float | Array = 0.02
    start: float | Array = 1.0
    duration: float | Array = 4.0

    def __call__(self, t):
        s = (t - self.start) / self.duration
        inside = (s >= 0.0) & (s <= 1.0)
        return jnp.where(inside, self.amplitude * jnp.sin(2.0 * jnp.pi * s), 0.0)


class RollYawVehicle(AbstractModel):
    """Linearised three-degree-of-freedom lateral / yaw / roll vehicle (eqs 43-45)
    driving at constant speed `V` over a terrain `z(x, y)`.

    State `[beta, psi, psi_dot, phi, phi_dot, x, y]` (slip angle, yaw, yaw rate,
    roll, roll rate, planar position of the centre of gravity), seven states as
    eq 49 counts. With `C = Cf + Cr`, `K = Cr lr - Cf lf`, `D = Cf lf^2 + Cr lr^2`,
    `Ixx° = Ixx + ms h^2 (1 - ms/m)`, `G = 1 + ms^2 h^2 / (m Ixx°)` and `T = sum T_i`:

        beta'  = -G C/(m V) beta + (-1 + K G/(m V^2)) psi' + Cf G/(m V) delta
                 + ms h Ms/(m V Ixx°) + ms^2 g h^2/(m V Ixx°) phi + G/(m V) T   (43)
        phi''  = ms g h/Ixx° phi + Ms/Ixx° - ms C h/(m Ixx°) beta
                 + ms K h/(m V Ixx°) psi' + Cf ms h/(m Ixx°) delta
                 + ms h/(m Ixx°) T                                            (44)
        psi''  = K/Izz beta - D/(V Izz) psi' + Cf lf/Izz delta
                 + sum T_i l_i / Izz                                          (45)
        x' = V cos(psi + beta),   y' = V sin(psi + beta)

    with the suspension moment of eq 39,

        Ms = -kf (phi - phi_f) - kr (phi - phi_r)
             - bf (phi' - phi_f') - br (phi' - phi_r').

    **Axes and signs.** Inertial `x, y` in the ground plane, `z` up (the
    terrain's elevation); body axes forward `(cos psi, sin psi)` and left
    `(-sin psi, cos psi)`; `phi > 0` rolls the body to the right (right side
    down), which is the sign for which eq 37's terms `+ms g h phi` and
    `+ms h V (beta' + psi')` hold (a left turn rolls the body outwards).

    **Wheels and terrain (eqs 38, 40-42).** The wheels are, in the numbering of
    eq 40, 1 front right, 2 front left, 3 rear right, 4 rear left, at body
    offsets `(l_i, +-yw/2)` from the centre of gravity with `l_i = lf` at the
    front and `-lr` at the rear; their contact points follow from `(x, y, psi)`.
    The terrain roll angles are `phi_f = (z_2 - z_1)/yw`,
    `phi_r = (z_4 - z_3)/yw` (eq 40, left minus right, so they share the sign of
    `phi`), their rates follow eqs 41-42 with each wheel's terrain gradient and
    the centre of gravity's velocity `V (cos(psi + beta), sin(psi + beta))`, as
    the paper writes them (the wheels' extra velocity from yaw rate is left out).

    **Terrain forces.** `T_i = -N_i grad z(p_i) . y_hat`, with `y_hat` the body's
    left axis: the lateral component of the tilted normal force, which pushes
    the vehicle downhill. Eq 38 prints it with a `+`, which is this force when
    `z` is measured downwards; with `z` up (eq 46 is an elevation) the `-` is the
    physical sign. `T_i l_i` is its yaw moment. The normal loads are the static
    axle loads, split evenly between left and right:
    `N_1 = N_2 = m g lr / (2 (lf + lr))`, `N_3 = N_4 = m g lf / (2 (lf + lr))`
    (no load transfer, consistent with the linearisation).

    **Defaults** are Table 5's means. `ha` (roll-axis height) is listed there
    but does not enter eqs 43-45; it is kept as a field for completeness. With
    these values `K < 0` and the vehicle is oversteering beyond its critical
    speed at `V = 10` m/s: the linear lateral/yaw dynamics have a real
    eigenvalue of about `+0.24 /s`, so the path drifts slowly (roll itself is
    well damped, about 1.3 Hz at damping ratio 0.5). The initial state is the
    fields `beta_0, ..., y_0` (zero, but starting at `y_0 = 4` m, off the
    terrain's cone point at the origin).

    Every field is a plain model field: any of them can be uncertain,
    e.g. `vp.Problem(model, {"kf": ..., "kr": ...}, ts)`.
    """

    terrain: AbstractTerrain = RollingTerrain()
    steering: AbstractSteering = ConstantSteer()
    Ixx: float | Array = 834.0
    Izz: float | Array = 2050.0
    m: float | Array = 2030.0
    ms: float | Array = 1830.0
    V: float | Array = 10.0
    h: float | Array = 0.35
    ha: float | Array = 0.21
    yw: float | Array = 1.56
    Cf: float | Array = 1440.0
    Cr: float | Array = 1280.0
    lf: float | Array = 0.43
    lr: float | Array = 0.33
    kf: float | Array = 30e3
    kr: float | Array = 30e3
    bf: float | Array = 3600.0
    br: float | Array = 3600.0
    g: float | Array = 9.8
    beta_0: float | Array = 0.0
    psi_0: float | Array = 0.0
    psi_dot_0: float | Array = 0.0
    phi_0: float | Array = 0.0
    phi_dot_0: float | Array = 0.0
    x_0: float | Array = 0.0
    y_0: float | Array = 4.0

    state_names = ("beta", "psi", "psi_dot", "phi", "phi_dot", "x", "y")

    def __check_init__(self):
        if not isinstance(self.terrain, AbstractTerrain):
            raise TypeError(
                f"`terrain` must be a vehpc.terrain.AbstractTerrain, got "
                f"{type(self.terrain)}"
            )
        if not isinstance(self.steering, AbstractSteering):
            raise TypeError(
                f"`steering` must be a vehpc.models.AbstractSteering (e.g. "
                f"ConstantSteer, LaneChange), got {type(self.steering)}"
            )
        for name in ("V", "yw", "m", "ms", "Ixx", "Izz", "lf", "lr"):
            value = getattr(self, name)
            if is_traced(value):
                continue
            if not np.all(np.asarray(value) > 0):
                raise ValueError(f"`{name}` must be positive, got {value!r}")

    def wheel_positions(
        self, y: Float[Array, " 7"]
    ) -> tuple[Float[Array, " 4"], Float[Array, " 4"]]:
        """Planar contact points `(px, py)` of wheels 1-4 (FR, FL, RR, RL)."""
        psi, x, yy = y[1], y[5], y[6]
        along = jnp.stack([self.lf, self.lf, -self.lr, -self.lr])
        side = 0.5 * self.yw * jnp.array([-1.0, 1.0, -1.0, 1.0])
        c, s = jnp.cos(psi), jnp.sin(psi)
        return x + along * c - side * s, yy + along * s + side * c

    def normal_loads(self) -> Float[Array, " 4"]:
        """Static wheel loads `N_1..N_4` (FR, FL, RR, RL) in newtons."""
        wheelbase = self.lf + self.lr
        front = 0.5 * self.m * self.g * self.lr / wheelbase
        rear = 0.5 * self.m * self.g * self.lf / wheelbase
        return jnp.stack([front, front, rear, rear])

    def terrain_inputs(self, y: Float[Array, " 7"]):
        """Terrain roll angles and rates, and the disturbance forces.

        **Returns:** `(phi_f, phi_r, phi_f_dot, phi_r_dot, T)` with `T` the four
        lateral forces `T_i` (eqs 38, 40-42).
        """
        beta, psi = y[0], y[1]
        px, py = self.wheel_positions(y)
        z, grad = jax.vmap(self.terrain.height_and_slope)(px, py)
        heading = psi + beta
        z_dot = self.V * (grad[:, 0] * jnp.cos(heading) + grad[:, 1] * jnp.sin(heading))
        phi_f = (z[1] - z[0]) / self.yw
        phi_r = (z[3] - z[2]) / self.yw
        phi_f_dot = (z_dot[1] - z_dot[0]) / self.yw
        phi_r_dot = (z_dot[3] - z_dot[2]) / self.yw
        lateral = -grad[:, 0] * jnp.sin(psi) + grad[:, 1] * jnp.cos(psi)
        forces = -self.normal_loads() * lateral
        return phi_f, phi_r, phi_f_dot, phi_r_dot, forces

    def _suspension_moment(self, y, terrain) -> Float[Array, ""]:
        phi, p = y[3], y[4]
        phi_f, phi_r, phi_f_dot, phi_r_dot, _ = terrain
        return (
            -self.kf * (phi - phi_f)
            - self.kr * (phi - phi_r)
            - self.bf * (p - phi_f_dot)
            - self.br * (p - phi_r_dot)
        )

    def suspension_moment(self, t, y: Float[Array, " 7"]) -> Float[Array, ""]:
        """Eq 39's roll moment `Ms` of the suspension on the body (N m)."""
        return self._suspension_moment(y, self.terrain_inputs(y))

    def load_transfer_ratio(self, t, y: Float[Array, " 7"]) -> Float[Array, ""]:
        """The lateral load transfer ratio `LTR = (N_right - N_left) / (m g)`
        that the suspension's roll moment makes, `-2 Ms / (m g yw)`: the
        moment `-Ms` on the axles moves `-Ms / yw` of load from the left
        wheels to the right ones. Positive when the right wheels carry more
        (the body rolled right, `phi > 0`, in a left turn); `|LTR| = 1` is a
        wheel lifting off. The unsprung masses and the roll centre's height
        are left out, as eqs 43-45 leave them out; at steady state on flat
        ground it equals `2 ms h (a_y / g + phi) / (m yw)`, `a_y = V (beta' +
        psi')`."""
        return -2.0 * self.suspension_moment(t, y) / (self.m * self.g * self.yw)

    def vector_field(self, t, y):
        beta, psi, r, phi, p = y[0], y[1], y[2], y[3], y[4]
        m, ms, V, h, g = self.m, self.ms, self.V, self.h, self.g
        Cf, Cr, lf, lr = self.Cf, self.Cr, self.lf, self.lr
        delta = self.steering(t)
        terrain = self.terrain_inputs(y)
        forces = terrain[4]
        T = jnp.sum(forces)
        T_moment = jnp.sum(forces * jnp.stack([lf, lf, -lr, -lr]))
        Ms = self._suspension_moment(y, terrain)
        C = Cf + Cr
        K = Cr * lr - Cf * lf
        D = Cf * lf**2 + Cr * lr**2
        I0 = self.Ixx + ms * h**2 * (1.0 - ms / m)
        G = 1.0 + ms**2 * h**2 / (m * I0)
        beta_dot = (
            -G * C / (m * V) * beta
            + (-1.0 + K * G / (m * V**2)) * r
            + Cf * G / (m * V) * delta
            + ms * h * Ms / (m * V * I0)
            + ms**2 * g * h**2 / (m * V * I0) * phi
            + G / (m * V) * T
        )
        p_dot = (
            ms * g * h / I0 * phi
            + Ms / I0
            - ms * C * h / (m * I0) * beta
            + ms * K * h / (m * V * I0) * r
            + Cf * ms * h / (m * I0) * delta
            + ms * h / (m * I0) * T
        )
        r_dot = (
            K / self.Izz * beta
            - D / (V * self.Izz) * r
            + Cf * lf / self.Izz * delta
            + T_moment / self.Izz
        )
        heading = psi + beta
        return jnp.stack(
            [beta_dot, r, r_dot, p, p_dot, V * jnp.cos(heading), V * jnp.sin(heading)]
        )

    def initial_state(self):
        values = (
            self.beta_0,
            self.psi_0,
            self.psi_dot_0,
            self.phi_0,
            self.phi_dot_0,
            self.x_0,
            self.y_0,
        )
        return jnp.stack(jnp.broadcast_arrays(*map(jnp.asarray, values))).astype(float)
