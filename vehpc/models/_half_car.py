"""The half car: the pitch-plane ride model of bounce and pitch."""

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._model import AbstractModel
from ._axles import check_positive, check_speed, rear_delay
from ._quarter_car import AbstractRoad, StepRoad


class HalfCar(AbstractModel):
    """A rigid body (heave `z` up, pitch `theta` nose up) on a front and a rear
    linear suspension and wheel, the rear wheel meeting the front's road a
    wheelbase later:

        m z''          = -Ff - Fr
        inertia theta'' = -a Ff + b Fr
        muf zf''       =  Ff + ktf (road(t) - zf)
        mur zr''       =  Fr + ktr (road(t - (a + b) / speed) - zr)

    with the suspension forces `Ff = ksf (z + a theta - zf) + cf (z' + a theta'
    - zf')` and `Fr = ksr (z - b theta - zr) + cr (z' - b theta' - zr')`
    (positive in compression), `a`, `b` the distances from the centre of mass
    to the front and rear axles. State `[z, z_dot, theta, theta_dot, zf,
    zf_dot, zr, zr_dot]`, displacements from static equilibrium; zero at the
    start by default.

    `speed` (m/s) sets the wheelbase delay; `None` (default) takes the road's
    own (`ISO8608Road.speed`). The defaults are an illustrative mid-size car's
    half: m = 600 kg, inertia = 800 kg m^2, a = 1.2 m, b = 1.4 m, ksf = 18
    kN/m, ksr = 20 kN/m, cf = cr = 1.5 kN s/m, muf = mur = 40 kg, ktf = ktr =
    200 kN/m. With `inertia = m a b` (dynamic index 1) the two ends decouple
    into quarter cars of sprung masses `m b / (a + b)` and `m a / (a + b)`.
    """

    road: AbstractRoad = StepRoad(height=0.05)
    speed: float | Array | None = None
    m: float | Array = 600.0
    inertia: float | Array = 800.0
    a: float | Array = 1.2
    b: float | Array = 1.4
    ksf: float | Array = 18e3
    ksr: float | Array = 20e3
    cf: float | Array = 1.5e3
    cr: float | Array = 1.5e3
    muf: float | Array = 40.0
    mur: float | Array = 40.0
    ktf: float | Array = 200e3
    ktr: float | Array = 200e3

    state_names = (
        "z", "z_dot", "theta", "theta_dot", "zf", "zf_dot", "zr", "zr_dot"
    )  # fmt: skip

    def __check_init__(self):
        check_speed(self, self.road, "road")
        check_positive(self, ("m", "inertia", "a", "b", "muf", "mur", "speed"))

    @property
    def delay(self):
        """The rear wheel's delay `(a + b) / speed` (s)."""
        return rear_delay(self, self.road)

    def suspension_forces(self, t, y: Float[Array, " 8"]):
        """`(Ff, Fr)`, the front and rear suspension forces (N, positive in
        compression)."""
        z, vz, th, vth, zf, vf, zr, vr = (y[i] for i in range(8))
        front = self.ksf * (z + self.a * th - zf) + self.cf * (vz + self.a * vth - vf)
        rear = self.ksr * (z - self.b * th - zr) + self.cr * (vz - self.b * vth - vr)
        return front, rear

    def suspension_travels(self, t, y: Float[Array, " 8"]):
        """`(z + a theta - zf, z - b theta - zr)`, each suspension's extension
        from its static length (m): the working space it uses."""
        return y[0] + self.a * y[2] - y[4], y[0] - self.b * y[2] - y[6]

    def tyre_forces(self, t, y: Float[Array, " 8"]):
        """`(ktf (road(t) - zf), ktr (road(t - delay) - zr))`, the tyres'
        dynamic loads (N, positive in compression, static load excluded)."""
        return (
            self.ktf * (self.road(t) - y[4]),
            self.ktr * (self.road(t - self.delay) - y[6]),
        )

    def body_acceleration(self, t, y: Float[Array, " 8"]) -> Float[Array, ""]:
        """`z''` at the centre of mass (m/s^2)."""
        return self.vector_field(t, y)[1]

    def vector_field(self, t, y):
        front, rear = self.suspension_forces(t, y)
        tyre_f, tyre_r = self.tyre_forces(t, y)
        return jnp.stack(
            [
                y[1],
                -(front + rear) / self.m,
                y[3],
                (-self.a * front + self.b * rear) / self.inertia,
                y[5],
                (front + tyre_f) / self.muf,
                y[7],
                (rear + tyre_r) / self.mur,
            ]
        )

    def initial_state(self):
        return jnp.zeros(8, float)
