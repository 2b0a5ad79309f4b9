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

vehpc's folder is kept to a size limit (`trim`, at import), which JAX's own
limit (`jax_compilation_cache_max_size`) would do at every write by scanning
the whole folder, and only in folders whose every entry it wrote with that
limit on.

`import vehpc` also asks XLA's CPU compiler for its LLVM IR kernel emitters
instead of its MLIR fusion emitters (`use_cpu_kernel_emitters`): they compile
vehpc's programs in a third less time, run them as fast and agree to
rounding (`benchmarks/README.md`, `bench_compile.py`). XLA reads the option when
the process compiles its first program, so it takes effect only if vehpc is
imported before that.
"""

import contextlib
import functools
import gc
import os
import threading

import equinox as eqx
import jax

from ._misc import swapped

# `VEHPC_COMPILATION_CACHE=0` (or off, false, no) leaves the cache off; a path
# puts it there; unset, it is `default_dir()`. JAX's own setting
# (`JAX_COMPILATION_CACHE_DIR` or `jax.config`) wins over both.
ENV = "VEHPC_COMPILATION_CACHE"
_OFF = ("0", "off", "false", "no")
# The folder's size limit, bytes with an optional K, M or G (powers of 1024);
# -1: none. The whole test suite's programs take about 70 MB, one study's
# 10-20 MB. A folder past it is trimmed when vehpc is imported (`trim`).
SIZE_ENV = "VEHPC_COMPILATION_CACHE_MAX_SIZE"
DEFAULT_MAX_SIZE = "1G"
# The suffixes of JAX's cache files.
_SUFFIXES = ("-cache", "-atime")
_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30}


def max_size(text: str) -> int:
    """A size limit in bytes from `text` (e.g. `"512M"`, `"2G"`, `"-1"`)."""
    value = text.strip().upper().removesuffix("B").removesuffix("I")
    number, unit = value.rstrip("KMG"), value[len(value.rstrip("KMG")) :]
    try:
        size = int(number) * _UNITS[unit] if number != "-1" else -1
    except (ValueError, KeyError):
        size = None
    if size is None or size < -1 or (size == -1 and unit):
        raise ValueError(
            f"{SIZE_ENV} must be a size in bytes with an optional K, M or G, or -1 "
            f"for no limit, e.g. 512M; got {text!r}"
        )
    return size


# `VEHPC_XLA_FLAGS=0` (or off, false, no) leaves `XLA_FLAGS` as it is.
FLAGS_ENV = "VEHPC_XLA_FLAGS"
_EMITTERS = "xla_cpu_use_fusion_emitters"


def use_cpu_kernel_emitters() -> bool:
    """Add `--xla_cpu_use_fusion_emitters=false` to `XLA_FLAGS` unless it sets
    that option already or `VEHPC_XLA_FLAGS` is off; whether it was added.
    Other platforms than the CPU do not read it."""
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get(FLAGS_ENV, "").strip().lower() in _OFF or _EMITTERS in flags:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --{_EMITTERS}=false".strip()
    return True


# Gen-1 collections per full one (Python's default: 10).
FULL_COLLECTION_EVERY = 100


def rarer_full_collections() -> None:
    """Run Python's full garbage collections every `FULL_COLLECTION_EVERY`
    gen-1 collections in this process (Python's default: 10), unless it is
    set higher already.

    Tracing and compiling a program makes many short-lived objects, and each
    full collection walks every object the process holds, JAX's traced and
    compiled programs included, so in a run that compiles dozens of programs
    the full collections take a share of the time that grows with the run.
    For the `vehpc` command's process; `import vehpc` leaves the user's
    collector as it is."""
    young, middle, full = gc.get_threshold()
    gc.set_threshold(young, middle, max(full, FULL_COLLECTION_EVERY))


def default_dir() -> str:
    """The per-user cache folder: `$XDG_CACHE_HOME/vehpc/jax`, else
    `~/.cache/vehpc/jax`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return os.path.join(base, "vehpc", "jax")


def enable_default() -> str | None:
    """Point JAX's persistent compilation cache at vehpc's folder unless it is
    set already or `VEHPC_COMPILATION_CACHE` turns it off, trimmed to
    `VEHPC_COMPILATION_CACHE_MAX_SIZE` (default `DEFAULT_MAX_SIZE`); the folder
    in use (`None`: off)."""
    setting = os.environ.get(ENV, "").strip()
    if setting.lower() in _OFF:
        return None
    own = jax.config.jax_compilation_cache_dir
    if own:
        return own
    path = setting if setting and setting.lower() not in ("1", "on") else default_dir()
    trim(path, max_size(os.environ.get(SIZE_ENV, DEFAULT_MAX_SIZE)))
    jax.config.update("jax_compilation_cache_dir", path)
    # Every program, not only those compiling for a second or more: a first
    # call compiles dozens of small ones, which together cost about as much.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


def trim(path: str, limit: int) -> None:
    """If JAX's cache files in `path` take more than `limit` bytes (-1: no
    limit), delete the least recently used (by the later of their access and
    modification times) until they take at most three quarters of it, so that
    a folder near the limit is not trimmed at every import. A process may pass
    the limit while it runs; the next import trims it back. A file another
    process deletes first is skipped (a deleted program is compiled again)."""
    if limit < 0:
        return
    try:
        entries = [e for e in os.scandir(path) if e.name.endswith(_SUFFIXES)]
    except OSError:  # no folder yet
        return
    files = []
    for entry in entries:
        try:
            stat = entry.stat()
        except OSError:
            continue
        files.append((max(stat.st_atime_ns, stat.st_mtime_ns), stat.st_size, entry))
    total = sum(size for _, size, _ in files)
    if total <= limit:
        return
    for _, size, entry in sorted(files, key=lambda f: f[:2]):
        if total <= limit * 3 // 4:
            break
        with contextlib.suppress(OSError):
            os.remove(entry.path)
        total -= size


@functools.cache
def _nan_jit(impl):
    """A compiled copy of `impl` whose traces are all made in NaN mode: a
    function of its own, since JAX shares traces between jits of one function."""

    def nan_mode(x, pred, index, msgs, *, on_error):
        return impl(x, pred, index, msgs, on_error=on_error)

    return eqx.filter_jit(nan_mode)


# Held while equinox's global mode is NaN, so that threads tracing solves at
# once set and restore it one at a time.
_NAN_MODE = threading.RLock()


@contextlib.contextmanager
def checks_as_nan():
    """While tracing `diffeqsolve`: equinox's runtime checks give NaNs instead
    of calling back to the host (see the module's docstring). equinox traces
    its checks through one compiled function, cached by its messages and
    shapes; inside, a copy of it with a cache of its own is used, so that no
    trace made here serves a check made elsewhere, or the reverse. A mode other
    than the default `"raise"` (e.g. `EQX_ON_ERROR=breakpoint`) is kept.

    equinox's mode is one for the process: threads that trace solves at once
    take turns (`_NAN_MODE`), and an equinox check another thread traces
    meanwhile gives NaNs too."""
    with _NAN_MODE:
        yield from _nan_mode()


def _nan_mode():
    try:
        from equinox import _errors

        mode = _errors.EQX_ON_ERROR
        impl = _errors.branched_error_if_impl
    except (ImportError, AttributeError):  # pragma: no cover - another layout
        yield
        return
    if mode != "raise":
        yield
        return
    nan = {"EQX_ON_ERROR": "nan", "branched_error_if_impl_jit": _nan_jit(impl)}
    with swapped(_errors, _NAN_MODE, **nan):
        yield
