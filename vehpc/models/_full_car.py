"""The seven-degree-of-freedom full-vehicle ride model."""

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._model import AbstractModel
from ._axles import check_positive, check_speed, rear_delay
from ._quarter_car import AbstractRoad, StepRoad

# Corners in the order front left, front right, rear left, rear right.
CORNERS = ("fl", "fr", "rl", "rr")


class FullCar(AbstractModel):
    """A rigid body (heave `z` up, pitch `theta` nose up, roll `phi` left side
    up) on four linear suspensions and wheels. Corner `i` at `(x_i, y_i)` from
    the centre of mass (`x = a` front, `-b` rear; `y = w / 2` left, `-w / 2`
    right, `w` the axle's track) moves by `z + x_i theta + y_i phi`, and

        m z''            = -sum F_i
        iy theta''       = -sum x_i F_i
        ix phi''         = -sum y_i F_i
        mu_i zu_i''      =  F_i + kt_i (road_i - zu_i)

    with `F_i = ks_i (z + x_i theta + y_i phi - zu_i) + c_i (...)'` (positive
    in compression). The left wheels run on `left`, the right ones on `right`,
    the rear wheels a wheelbase `(a + b) / speed` after the front ones. Two
    independent `ISO8608Road`s make incoherent tracks (coherence 0 at every
    wavelength), the same road twice fully coherent ones (no roll input).
    State `[z, z', theta, theta', phi, phi', zu_fl, zu_fl', zu_fr, zu_fr',
    zu_rl, zu_rl', zu_rr, zu_rr']`, zero at the start.

    `speed` (m/s) sets the wheelbase delay; `None` (default) takes the left
    road's (`ISO8608Road.speed`). Defaults, an illustrative mid-size car: m =
    1200 kg, ix = 450 kg m^2, iy = 1600 kg m^2, a = 1.2 m, b = 1.4 m, tracks
    1.5 m, front and rear springs 18 and 20 kN/m, dampers 1.5 kN s/m, wheels
    40 kg on tyres of 200 kN/m; per-axle values for both of its corners.
    """

    left: AbstractRoad = StepRoad(height=0.05)
    right: AbstractRoad = StepRoad(height=0.0)
    speed: float | Array | None = None
    m: float | Array = 1200.0
    ix: float | Array = 450.0
    iy: float | Array = 1600.0
    a: float | Array = 1.2
    b: float | Array = 1.4
    track_f: float | Array = 1.5
    track_r: float | Array = 1.5
    ksf: float | Array = 18e3
    ksr: float | Array = 20e3
    cf: float | Array = 1.5e3
    cr: float | Array = 1.5e3
    muf: float | Array = 40.0
    mur: float | Array = 40.0
    ktf: float | Array = 200e3
    ktr: float | Array = 200e3

    state_names = (
        "z", "z_dot", "theta", "theta_dot", "phi", "phi_dot",
        "zu_fl", "zu_fl_dot", "zu_fr", "zu_fr_dot",
        "zu_rl", "zu_rl_dot", "zu_rr", "zu_rr_dot",
    )  # fmt: skip

    def __check_init__(self):
        check_speed(self, self.left, "left road")
        check_positive(
            self,
            ("m", "ix", "iy", "a", "b", "track_f", "track_r", "muf", "mur", "speed"),
        )

    @property
    def delay(self):
        """The rear wheels' delay `(a + b) / speed` (s)."""
        return rear_delay(self, self.left)

    def corners(self):
        """Per corner (`CORNERS`' order): `x_i`, `y_i`, spring, damper, wheel
        mass and tyre stiffness."""
        half_f, half_r = self.track_f / 2, self.track_r / 2
        x = (self.a, self.a, -self.b, -self.b)
        y = (half_f, -half_f, half_r, -half_r)
        front = (self.ksf, self.cf, self.muf, self.ktf)
        rear = (self.ksr, self.cr, self.mur, self.ktr)
        per_axle = (front, front, rear, rear)
        return tuple((x[i], y[i], *per_axle[i]) for i in range(4))

    def suspension_travels(self, t, y: Float[Array, " 14"]) -> tuple:
        """The four suspensions' extensions from their static lengths (m): the
        working space they use."""
        z, th, ph = y[0], y[2], y[4]
        return tuple(
            z + xi * th + yi * ph - y[6 + 2 * i]
            for i, (xi, yi, *_) in enumerate(self.corners())
        )

    def suspension_forces(self, t, y: Float[Array, " 14"]) -> tuple:
        """The four suspension forces (N, positive in compression)."""
        vz, vth, vph = y[1], y[3], y[5]
        forces = []
        travels = self.suspension_travels(t, y)
        for i, (xi, yi, k, c, _, _) in enumerate(self.corners()):
            rate = vz + xi * vth + yi * vph - y[7 + 2 * i]
            forces.append(k * travels[i] + c * rate)
        return tuple(forces)

    def tyre_forces(self, t, y: Float[Array, " 14"]) -> tuple:
        """The four tyres' dynamic loads `kt_i (road_i - zu_i)` (N, positive in
        compression, static load excluded), the rear ones on the roads a
        wheelbase later."""
        late = t - self.delay
        roads = (self.left(t), self.right(t), self.left(late), self.right(late))
        return tuple(
            corner[5] * (roads[i] - y[6 + 2 * i])
            for i, corner in enumerate(self.corners())
        )

    def body_acceleration(self, t, y: Float[Array, " 14"]) -> Float[Array, ""]:
        """`z''` at the centre of mass (m/s^2)."""
        return self.vector_field(t, y)[1]

    def vector_field(self, t, y):
        forces = self.suspension_forces(t, y)
        tyres = self.tyre_forces(t, y)
        corners = self.corners()
        heave = -sum(forces) / self.m
        pitch = -sum(c[0] * f for c, f in zip(corners, forces, strict=True)) / self.iy
        roll = -sum(c[1] * f for c, f in zip(corners, forces, strict=True)) / self.ix
        out = [y[1], heave, y[3], pitch, y[5], roll]
        for i, (corner, force, tyre) in enumerate(
            zip(corners, forces, tyres, strict=True)
        ):
            out += [y[7 + 2 * i], (force + tyre) / corner[4]]
        return jnp.stack(out)

    def initial_state(self):
        return jnp.zeros(14, float)
