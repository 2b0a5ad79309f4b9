"""Dtype conversions at the library's entry points."""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike


def real_array(x: ArrayLike) -> Array:
    """`x` as a JAX array, an integer or boolean array converted to the default
    float dtype: what arithmetic with the float parameters promotes it to,
    written out so that `jax_numpy_dtype_promotion="strict"` accepts it too.
    Floating and complex arrays, and weakly typed values (Python scalars, which
    strict promotion accepts), are returned as they are."""
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.inexact) or x.weak_type:
        return x
    return x.astype(float)
