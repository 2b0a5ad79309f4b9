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
