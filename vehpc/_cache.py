"""JAX's persistent compilation cache, on by default, and solves it can hold.

A compiled program is written to JAX's persistent cache only if it holds no
host callback. equinox's runtime checks (`eqx.error_if`, in its default
`EQX_ON_ERROR=raise`) are host callbacks, and diffrax stages some in every
`diffeqsolve` whose inputs are traced (the order of `saveat.ts`, the sign of
`dt0`), so no program of vehpc's was cached. vehpc checks those inputs itself
before anything is compiled (`Problem`'s strictly increasing `ts`, `Integrator`'s
positive `dt0`, positive window spans in adaptive MEgPC), and reports every
member whose solve failed or is not finite (`SolveError`), so `diffeqsolve` is
traced with equinox's checks turning a violated one into NaNs (`checks_as_nan`),
which vehpc then reports. vehpc's own staged checks keep raising.
"""

import contextlib
import functools
import os

import equinox as eqx
import jax

# `VEHPC_COMPILATION_CACHE=0` (or off, false, no) leaves the cache off; a path
# puts it there; unset, it is `default_dir()`. JAX's own setting
# (`JAX_COMPILATION_CACHE_DIR` or `jax.config`) wins over both.
ENV = "VEHPC_COMPILATION_CACHE"
_OFF = ("0", "off", "false", "no")


def default_dir() -> str:
    """The per-user cache folder: `$XDG_CACHE_HOME/vehpc/jax`, else
    `~/.cache/vehpc/jax`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return os.path.join(base, "vehpc", "jax")


def enable_default() -> str | None:
    """Point JAX's persistent compilation cache at vehpc's folder unless it is
    set already or `VEHPC_COMPILATION_CACHE` turns it off; the folder in use
    (`None`: off)."""
    setting = os.environ.get(ENV, "").strip()
    if setting.lower() in _OFF:
        return None
    own = jax.config.jax_compilation_cache_dir
    if own:
        return own
    path = setting if setting and setting.lower() not in ("1", "on") else default_dir()
    jax.config.update("jax_compilation_cache_dir", path)
    # Every program, not only those compiling for a second or more: a first
    # call compiles dozens of small ones, which together cost about as much.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


@functools.cache
def _nan_jit(impl):
    """A compiled copy of `impl` whose traces are all made in NaN mode: a
    function of its own, since JAX shares traces between jits of one function."""

    def nan_mode(x, pred, index, msgs, *, on_error):
        return impl(x, pred, index, msgs, on_error=on_error)

    return eqx.filter_jit(nan_mode)


@contextlib.contextmanager
def checks_as_nan():
    """While tracing `diffeqsolve`: equinox's runtime checks give NaNs instead
    of calling back to the host (see the module's docstring). equinox traces
    its checks through one compiled function, cached by its messages and
    shapes; inside, a copy of it with a cache of its own is used, so that no
    trace made here serves a check made elsewhere, or the reverse. A mode other
    than the default `"raise"` (e.g. `EQX_ON_ERROR=breakpoint`) is kept."""
    try:
        from equinox import _errors

        mode = _errors.EQX_ON_ERROR
        shared = _errors.branched_error_if_impl_jit
        impl = _errors.branched_error_if_impl
    except (ImportError, AttributeError):  # pragma: no cover - another layout
        yield
        return
    if mode != "raise":
        yield
        return
    _errors.EQX_ON_ERROR = "nan"
    _errors.branched_error_if_impl_jit = _nan_jit(impl)
    try:
        yield
    finally:
        _errors.EQX_ON_ERROR = mode
        _errors.branched_error_if_impl_jit = shared
