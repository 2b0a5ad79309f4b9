"""The quarter car of paper section 4.1 (eqs 28-29, Table 2)."""

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Real

from .._model import AbstractModel


class AbstractRoad(eqx.Module):
    """A road profile `z(t)` under the wheel (the forcing of eq 29)."""

    @abc.abstractmethod
    def __call__(self, t: Real[ArrayLike, ""]) -> Float[Array, ""]:
        """Road height at time `t` in metres."""


class StepRoad(AbstractRoad):
    """A step of `height` metres at time `time` (paper: 0.2 m at t = 0)."""

    height: float | Array = 0.2
    time: float | Array = 0.0

    def __call__(self, t):
        return jnp.where(t >= self.time, self.height, 0.0)


class SineRoad(AbstractRoad):
    """`amplitude * sin(2 pi t / period)` (paper: 0.1 m, 1 s)."""

    amplitude: float | Array = 0.1
    period: float | Array = 1.0

    def __call__(self, t):
        return self.amplitude * jnp.sin(2.0 * jnp.pi * t / self.period)


class QuarterCar(AbstractModel):
    """Two-mass quarter car with a cubic suspension spring (eqs 28-29).

        ms x1'' = -ks (x1 - x2)^3 - c (x1' - x2')
        mu x2'' =  ks (x1 - x2)^3 + c (x1' - x2') + ku (z(t) - x2)

    State `[x1, x1_dot, x2, x2_dot]`. Defaults are Table 2's means: ks = 400
    N/m^3, ku = 2000 N/m, ms = 20 kg, mu = 40 kg, c = 600 N s/m. The initial
    state is `(x1_0, v1_0, x2_0, v2_0)`, zero by default; these are fields, so
    they can be uncertain too. `spring="linear"` (static) makes the spring
    force `ks (x1 - x2)`, ks in N/m: the linear quarter car of ride studies,
    whose response to a road has a closed-form frequency response.

    `damper` (static) chooses the control law of a semi-active damper on top
    of the passive `c`: `"passive"` (default) none; `"skyhook"` follows the
    force `c_sky x1'` of an ideal damper to the sky, `"groundhook"` the force
    `-c_ground x2'` of one to the ground, wherever that force dissipates (has
    the sign of `x1' - x2'`; elsewhere it adds nothing), its coefficient
    capped at `c_max` (N s/m, default 5000): `sign(x1' - x2') min(|ideal|,
    c_max |x1' - x2'|)`, continuous in the state, so adaptive steps do not
    chatter where the law switches.
    """

    road: AbstractRoad = StepRoad()
    ks: float | Array = 400.0
    ku: float | Array = 2000.0
    ms: float | Array = 20.0
    mu: float | Array = 40.0
    c: float | Array = 600.0
    x1_0: float | Array = 0.0
    v1_0: float | Array = 0.0
    x2_0: float | Array = 0.0
    v2_0: float | Array = 0.0
    c_sky: float | Array = 0.0
    c_ground: float | Array = 0.0
    c_max: float | Array = 5000.0
    spring: str = eqx.field(default="cubic", static=True)
    damper: str = eqx.field(default="passive", static=True)

    state_names = ("x1", "x1_dot", "x2", "x2_dot")

    def __check_init__(self):
        if self.spring not in ("cubic", "linear"):
            raise ValueError(
                f"`spring` must be 'cubic' (eq 28) or 'linear', got {self.spring!r}"
            )
        if self.damper not in ("passive", "skyhook", "groundhook"):
            raise ValueError(
                "`damper` must be 'passive', 'skyhook' or 'groundhook', got "
                f"{self.damper!r}"
            )

    def suspension_travel(self, t, y: Float[Array, " 4"]) -> Float[Array, ""]:
        """`x1 - x2`, the suspension's extension from its static length (m);
        its magnitude against the bump-stop clearance is the working-space
        check."""
        return y[0] - y[2]

    def tyre_force(self, t, y: Float[Array, " 4"]) -> Float[Array, ""]:
        """`ku (z(t) - x2)`, the tyre's dynamic load (N, positive in
        compression; the static load is not part of eqs 28-29, whose states are
        displacements from static equilibrium). A wheel leaves the road where
        it falls below minus the static load."""
        return self.ku * (self.road(t) - y[2])

    def damper_force(self, t, y: Float[Array, " 4"]) -> Float[Array, ""]:
        """The damper's force (N, positive in compression: it pushes the body
        down and the wheel up when `x1' > x2'`), the passive `c (x1' - x2')`
        plus the semi-active law's."""
        v1, v2 = y[1], y[3]
        relative = v1 - v2
        force = self.c * relative
        if self.damper == "passive":
            return force
        ideal = self.c_sky * v1 if self.damper == "skyhook" else -self.c_ground * v2
        capped = jnp.sign(relative) * jnp.minimum(
            jnp.abs(ideal), self.c_max * jnp.abs(relative)
        )
        return force + jnp.where(ideal * relative > 0, capped, 0.0)

    def body_acceleration(self, t, y: Float[Array, " 4"]) -> Float[Array, ""]:
        """`x1''` (m/s^2), the sprung mass's acceleration: what ride comfort is
        judged on (`vehpc.qoi.WeightedRMS` weights it as ISO 2631-1 does)."""
        return self.vector_field(t, y)[1]

    def vector_field(self, t, y):
        v1, v2 = y[1], y[3]
        travel = self.suspension_travel(t, y)
        spring = self.ks * (travel**3 if self.spring == "cubic" else travel)
        damping = self.damper_force(t, y)
        tyre = self.tyre_force(t, y)
        a1 = -(spring + damping) / self.ms
        a2 = (spring + damping + tyre) / self.mu
        return jnp.stack([v1, a1, v2, a2])

    def initial_state(self):
        return jnp.stack(
            jnp.broadcast_arrays(
                *map(jnp.asarray, (self.x1_0, self.v1_0, self.x2_0, self.v2_0))
            )
        ).astype(float)
