import gc
import os
from pathlib import Path

import jax

# The suite's programs in JAX's persistent cache, shared by the test workers
# and the subprocesses they start (a fresh clone starts it empty).
os.environ.setdefault(
    "VEHPC_COMPILATION_CACHE",
    str(Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax"),
)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_collection_modifyitems(items):
    """The slow tests first (in their collection order): the workers share
    them out at the start and the short ones fill in behind, so no worker
    starts a minute-long test when the others are nearly done."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


# Each compiled XLA program holds a few memory mappings, and a Linux process
# may hold at most vm.max_map_count (65530) of them: a worker that compiles
# the programs of half the suite crosses it and crashes ("cannot allocate
# memory"). Between modules, past half of it, the in-process caches are
# dropped; later programs come back from the persistent cache or recompile.
_MAPPINGS_LIMIT = 30_000


def _mappings() -> int:
    try:
        with open("/proc/self/maps") as maps:
            return sum(1 for _ in maps)
    except OSError:  # not Linux
        return 0


def pytest_runtest_teardown(item, nextitem):
    if nextitem is not None and nextitem.module is item.module:
        return
    if _mappings() > _MAPPINGS_LIMIT:
        jax.clear_caches()
        gc.collect()
