"""Random road profiles of the ISO 8608 classes, as a spectral expansion in
independent standard normal inputs.

ISO 8608 gives a road's one-sided displacement PSD in the spatial frequency
`n` (cycles/m) as `Gd(n) = Gd(n0) (n / n0)^-w`, `n0 = 0.1`, waviness `w = 2`,
with `Gd(n0)` of class A 16e-6 m^3 and four times more per class up to H
(geometric means of the class bands). On a road of length `L` the profile is
expanded in the Fourier modes `n_k = k / L` inside the band `[n_lo, n_hi]`:

    z(x) = sum_k sigma_k (a_k cos(2 pi n_k x) + b_k sin(2 pi n_k x)),

with `a_k`, `b_k` independent standard normals and `sigma_k^2` the integral of
`Gd` over the mode's share of the band, `[n_k - 1/(2L), n_k + 1/(2L)]`. A
stationary Gaussian process periodic on `L` has exactly these modes as its
Karhunen-Loeve functions, and `Gd` decreases, so the first `n_terms` modes are
its truncated expansion by decreasing variance. The wheel sees `z(speed * t)`.
"""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._distributions import Normal
from ._quarter_car import AbstractRoad

# Gd(n0) of class A (m^3); each class to H has four times the one before.
_CLASS_A = 16e-6
CLASSES = "ABCDEFGH"
N0 = 0.1  # cycles/m


def _band_integral(gd0: float, w: float, lo, hi):
    """`int_lo^hi gd0 (n / N0)^-w dn`."""
    if w == 1.0:
        return gd0 * N0 * np.log(hi / lo)
    return gd0 * N0**w * (lo ** (1 - w) - hi ** (1 - w)) / (w - 1)


class ISO8608Road(AbstractRoad):
    """A random road of ISO 8608 class `road_class` ("A" to "H"), `2 n_terms`
    standard normal inputs `xi` (the `a_k`, then the `b_k`), driven at `speed`
    (m/s).

    **Arguments** (all but `xi` and `speed` fix the compiled structure):

    - `road_class`: "A" (very good) to "H" (very poor); `Gd(0.1) = 16e-6 *
      4^class` m^3.
    - `n_terms`: Fourier modes kept, the lowest in the band.
    - `speed`: m/s, positive.
    - `length`: the road's period `L` in metres (mode spacing `1 / L`),
      default 200.
    - `band`: `(n_lo, n_hi)` in cycles/m, default ISO 8608's `(0.011, 2.83)`;
      the modes must fit inside it.
    - `waviness`: `w`, default 2.
    - `xi`: the `2 n_terms` inputs, zeros (a flat road) by default; name them
      as uncertain inputs with `uncertain()`.
    """

    xi: tuple
    speed: float | Array
    road_class: str = eqx.field(static=True)
    length: float = eqx.field(static=True)
    band: tuple[float, float] = eqx.field(static=True)
    waviness: float = eqx.field(static=True)

    def __init__(
        self,
        road_class: str = "C",
        n_terms: int = 20,
        speed: float | Array = 20.0,
        *,
        length: float = 200.0,
        band: tuple[float, float] = (0.011, 2.83),
        waviness: float = 2.0,
        xi=None,
    ):
        if not (isinstance(road_class, str) and road_class in CLASSES):
            raise ValueError(
                f"`road_class` must be one of {', '.join(CLASSES)} (ISO 8608), "
                f"got {road_class!r}"
            )
        if isinstance(n_terms, bool) or not isinstance(n_terms, int) or n_terms < 1:
            raise ValueError(f"`n_terms` must be a positive integer, got {n_terms!r}")
        if isinstance(speed, (int, float)) and not (0 < speed < math.inf):
            raise ValueError(
                f"`speed` must be positive and finite (the road is a function of "
                f"the distance travelled), got {speed!r}"
            )
        if not (0 < float(length) < math.inf):
            raise ValueError(f"`length` must be positive and finite, got {length!r}")
        lo, hi = (float(v) for v in band)
        if not (0 < lo < hi < math.inf):
            raise ValueError(f"`band` must be 0 < n_lo < n_hi, got {band!r}")
        if not (0 < float(waviness) < math.inf):
            raise ValueError(f"`waviness` must be positive, got {waviness!r}")
        self.road_class, self.length = road_class, float(length)
        self.band, self.waviness = (lo, hi), float(waviness)
        first = math.ceil(lo * self.length)
        if (first + n_terms - 1) / self.length > hi:
            raise ValueError(
                f"{n_terms} modes of spacing 1/{self.length:g} cycles/m from "
                f"{first / self.length:.4g} do not fit in the band [{lo:g}, {hi:g}]:"
                " lower `n_terms` or lengthen `length`"
            )
        if xi is None:
            xi = (0.0,) * (2 * n_terms)
        xi = tuple(xi)
        if len(xi) != 2 * n_terms:
            raise ValueError(
                f"`xi` must hold 2 n_terms = {2 * n_terms} values, got {len(xi)}"
            )
        self.xi, self.speed = xi, speed

    @property
    def n_terms(self) -> int:
        return len(self.xi) // 2

    @property
    def gd0(self) -> float:
        """`Gd(n0)` of the class, m^3."""
        return _CLASS_A * 4.0 ** CLASSES.index(self.road_class)

    def psd(self, n) -> np.ndarray:
        """ISO 8608's `Gd(n)` (m^3) at spatial frequencies `n` (cycles/m)."""
        return self.gd0 * (np.asarray(n, float) / N0) ** -self.waviness

    @property
    def frequencies(self) -> np.ndarray:
        """The modes' spatial frequencies `n_k` (cycles/m)."""
        first = math.ceil(self.band[0] * self.length)
        return (first + np.arange(self.n_terms)) / self.length

    @property
    def sigmas(self) -> np.ndarray:
        """The modes' standard deviations `sigma_k` (m): `Gd` integrated over
        each mode's share of the band."""
        n, half = self.frequencies, 0.5 / self.length
        lo = np.clip(n - half, *self.band)
        hi = np.clip(n + half, *self.band)
        return np.sqrt(_band_integral(self.gd0, self.waviness, lo, hi))

    def variance_captured(self) -> float:
        """The modes' share of the variance of the whole band, `sum sigma_k^2 /
        int Gd` (1 when they cover it; wavelengths longer than `length` are
        not represented)."""
        total = _band_integral(self.gd0, self.waviness, *self.band)
        return float(np.sum(self.sigmas**2) / total)

    def uncertain(self, prefix: str = "road") -> dict:
        """The inputs `{f"{prefix}.xi[i]": Normal(0, 1)}`, for a `Problem`
        whose model holds this road at the field path `prefix`."""
        return {f"{prefix}.xi[{i}]": Normal(0.0, 1.0) for i in range(len(self.xi))}

    def __call__(self, t):
        phase = 2.0 * jnp.pi * jnp.asarray(self.frequencies) * (self.speed * t)
        n = self.n_terms
        sigmas = jnp.asarray(self.sigmas)
        a = jnp.stack([jnp.asarray(x, float) for x in self.xi[:n]])
        b = jnp.stack([jnp.asarray(x, float) for x in self.xi[n:]])
        return jnp.sum(sigmas * (a * jnp.cos(phase) + b * jnp.sin(phase)))
