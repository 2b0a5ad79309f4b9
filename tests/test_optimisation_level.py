"""The suite compiles at XLA's backend optimisation level 0 (`conftest.py`);
users compile at XLA's default. The same Monte Carlo, gPC and adaptive MEgPC
runs in a process at the default level give the same numbers to rounding
(measured: 2e-16, 1.4e-15 and 1e-14 relative) and the same partition."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
from helpers import Decay

import vehpc as vp

_CHILD = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, sys.argv[1])
    from test_optimisation_level import statistics
    print(json.dumps(statistics()))
    """
)


def statistics() -> dict:
    problem = vp.Problem(
        Decay(),
        {"k": vp.Uniform(0.5, 1.5), "y0": vp.Normal(1.0, 0.1)},
        jnp.linspace(0.0, 2.0, 9),
    )
    mc = vp.monte_carlo(problem, 64, "lhs", key=jax.random.key(3))
    pc = vp.gpc(problem, 3)
    me = vp.megpc(problem, 2, vp.AdaptiveSplitting(theta1=1e-4))
    return {
        "flags": os.environ.get("XLA_FLAGS", ""),
        "mc": np.asarray(mc.std).tolist(),
        "gpc": np.asarray(pc.std).tolist(),
        "megpc": np.asarray(me.std).tolist(),
        "elements": len(me.elements),
    }


def test_default_optimisation_level_gives_the_same_numbers():
    here = os.path.dirname(__file__)
    flags = " ".join(
        f
        for f in os.environ.get("XLA_FLAGS", "").split()
        if "xla_backend_optimization_level" not in f
    )
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, here],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    default = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "xla_backend_optimization_level" not in default["flags"]
    ours = statistics()
    assert "xla_backend_optimization_level=0" in ours["flags"]
    assert default["elements"] == ours["elements"]
    for name in ("mc", "gpc", "megpc"):
        np.testing.assert_allclose(default[name], ours[name], rtol=1e-12, atol=0)
