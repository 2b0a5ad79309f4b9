"""glibc's allocator keeps the blocks vehpc's calls free (`vehpc._malloc`)."""

import resource

import numpy as np
import pytest

from vehpc import _malloc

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
