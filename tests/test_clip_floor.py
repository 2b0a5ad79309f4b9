"""`short_clip_floor`: diffrax's `t1` less 100 ULPs in a few operations, with
the same bits as equinox's 100 calls of `prevbefore`."""

import diffrax
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vehpc._clip_floor import predecessors, short_clip_floor

PREVBEFORE = eqxi.prevbefore


def _edges(dtype) -> np.ndarray:
    fi = np.finfo(dtype)
    smallest = np.nextafter(dtype(0), dtype(1))  # the least subnormal
    special = [0.0, -0.0, 1.0, -1.0, 10.0, 2.0, 0.5, fi.tiny, -fi.tiny]
    special += [smallest, -smallest, 3 * smallest, 2 * fi.tiny, fi.max, -fi.max]
    special += [fi.max / 2, -fi.max / 2, np.inf, -np.inf, np.nan]
    # Around the bound of the bit steps and across binades.
    bound = fi.tiny * 2.0 ** (fi.nmant + 8)
    special += [bound, -bound, bound * (1 - fi.eps), 2.0**-20, 1.0 + fi.eps]
    rng = np.random.default_rng(0)
    exponents = rng.integers(fi.minexp - fi.nmant, fi.maxexp, 400)
    scattered = rng.standard_normal(400) * 2.0 ** exponents.astype(float)
    with np.errstate(over="ignore"):
        return np.concatenate([np.asarray(special, float), scattered]).astype(dtype)


def _bits(x) -> np.ndarray:
    x = np.asarray(x)
    return x.view(np.int64 if x.dtype == np.float64 else np.int32)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("n", [1, 2, 100])
def test_predecessors_are_equinox_bits(dtype, n):
    x = jnp.asarray(_edges(dtype))

    @jax.jit
    def chain(x):
        for _ in range(n):
            x = PREVBEFORE(x)
        return x

    def one(v):  # a scalar at a time: the loop's condition is the whole array's
        return predecessors(v, jnp.asarray(n, jnp.int32))

    got = jax.vmap(one)(x)
    assert got.dtype == x.dtype
    np.testing.assert_array_equal(_bits(got), _bits(chain(x)))
    # Whole arrays: the bit steps for all or the loop for all.
    np.testing.assert_array_equal(
        _bits(predecessors(x, jnp.asarray(n, jnp.int32))), _bits(chain(x))
    )


def _clip_chain(t1):
    """What `diffrax._integrate.loop` computes."""
    for _ in range(100):
        t1 = eqxi.prevbefore(t1)
    return t1


def _instructions(fn, *args) -> int:
    """The compiled program's instruction count (a new function: a trace of
    `fn` made in another mode is not reused)."""
    text = jax.jit(lambda *a: fn(*a)).lower(*args).compile().as_text()
    return sum(1 for line in text.splitlines() if " = " in line)


def test_chain_inside_the_context():
    t1s = jnp.asarray(_edges(np.float64))
    outside = jax.vmap(_clip_chain)(t1s)
    with short_clip_floor():
        inside = jax.jit(jax.vmap(_clip_chain))(t1s)
        small = _instructions(_clip_chain, t1s[0])
    np.testing.assert_array_equal(_bits(inside), _bits(outside))
    # equinox's 100 calls stay in the program; here only the last link does.
    large = _instructions(_clip_chain, t1s[0])
    assert small < large / 5, (small, large)
    assert eqxi.prevbefore is PREVBEFORE


def test_restored_after_an_error():
    with pytest.raises(RuntimeError), short_clip_floor():
        assert eqxi.prevbefore is not PREVBEFORE
        raise RuntimeError
    assert eqxi.prevbefore is PREVBEFORE


def test_identity_derivative():
    with short_clip_floor():
        assert float(jax.grad(_clip_chain)(jnp.asarray(3.0))) == 1.0
        assert float(jax.jacfwd(_clip_chain)(jnp.asarray(-3.0))) == 1.0
        assert float(jax.grad(_clip_chain)(jnp.asarray(0.0))) == 1.0


def _decay(t1):
    ts = jnp.linspace(0.0, 1.0, 11) * t1
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: -y + jnp.sin(3 * t)),
        diffrax.Tsit5(),
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=jnp.asarray(1.0),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-10),
    )
    return sol.ys


def test_diffeqsolve_same_bits():
    """A solve traced in the context runs as one traced outside and gives the
    same bits (no step lands near this floor; `test_chain_inside_the_context`
    checks the floor's own bits)."""
    t1 = jnp.asarray(2.5)
    outside = jax.jit(_decay)(t1)
    with short_clip_floor():
        inside = jax.jit(lambda t: _decay(t) + 0.0)(t1)
    np.testing.assert_array_equal(_bits(inside), _bits(outside))
