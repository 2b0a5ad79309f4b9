"""Host memory: glibc's allocator keeps the blocks vehpc's calls free
(`vehpc._malloc`), and aligned host arrays go to the CPU device uncopied."""

import resource

import jax
import numpy as np
import pytest

from vehpc import _malloc
from vehpc._misc import aligned_empty, on_device

glibc = pytest.mark.skipif(_malloc._glibc() is None, reason="not glibc")


def _faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


@glibc
def test_import_keeps_freed_blocks():
    """After `import vehpc`, a 16 MiB block freed and allocated again is the
    same memory: filling it again faults no page in (glibc's defaults may give
    it back and fault every page of the next one in, as the heap lies)."""
    assert _malloc.tuned
    faults = []
    for _ in range(4):
        start = _faults()
        block = np.ones(2 << 20)  # 16 MiB, every page written
        del block
        faults.append(_faults() - start)
    assert sum(faults[1:]) < 50, faults


@pytest.mark.parametrize(
    "name, value",
    [("VEHPC_MALLOC", "0"), ("VEHPC_MALLOC", "off"), ("MALLOC_TRIM_THRESHOLD_", "1")],
)
def test_thresholds_left_alone_when_asked(monkeypatch, name, value):
    """`VEHPC_MALLOC=0` (or off), or glibc's own variables, leave the
    allocator as it is."""
    monkeypatch.setenv(name, value)
    assert not _malloc.keep_freed_memory()


@pytest.mark.parametrize("shape", [(3,), (5, 7), (2, 3, 4, 5)])
@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int32])
def test_aligned_host_array_goes_to_the_device_without_a_copy(shape, dtype):
    """`aligned_empty`'s arrays start at 64 bytes, and the CPU device takes
    their memory as it is: the values written stay, and nothing is copied."""
    x = aligned_empty(shape, dtype)
    assert x.shape == shape and x.dtype == dtype and x.ctypes.data % 64 == 0
    x[...] = np.arange(x.size, dtype=dtype).reshape(shape)
    y = on_device(x, private=True)
    np.testing.assert_array_equal(np.asarray(y), np.arange(x.size).reshape(shape))
    if jax.default_backend() == "cpu" and y.dtype == x.dtype:
        assert y.unsafe_buffer_pointer() == x.ctypes.data
