"""A Monte Carlo run across two processes (jax.distributed on the CPU), with
chunks split over the processes or on the global mesh, equals the one-process
run."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import Decay

import vehpc as vp

_CHILD = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    rank = int(sys.argv[3])
    jax.distributed.initialize(sys.argv[2], num_processes=2, process_id=rank)
    sys.path.insert(0, sys.argv[1])
    from test_processes import run
    print(json.dumps({mode: run(mode) for mode in ("chunks", "mesh")}))
    """
)


def run(across_processes: str = "chunks") -> dict:
    problem = vp.Problem(
        Decay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0.0, 2.0, 9)
    )
    mc = vp.monte_carlo(
        problem,
        n=100,
        key=jax.random.key(7),
        chunk_size=16,
        histogram=([1.0], jnp.linspace(0.0, 1.0, 11)),
        across_processes=across_processes,
    )
    return {
        "mean": np.asarray(mc.mean).tolist(),
        "var": np.asarray(mc.var).tolist(),
        "counts": np.asarray(mc.histogram.counts).tolist(),
        "processes": jax.process_count(),
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_match_one():
    here = os.path.dirname(__file__)
    address = f"localhost:{_free_port()}"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    children = [
        subprocess.Popen(
            [sys.executable, "-c", _CHILD, here, address, str(rank)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for rank in (0, 1)
    ]
    outputs = [child.communicate(timeout=300) for child in children]
    for child, (_, err) in zip(children, outputs, strict=True):
        assert child.returncode == 0, err[-2000:]
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    one = run()
    assert one["processes"] == 1
    for r in results:
        for mode in ("chunks", "mesh"):
            assert r[mode]["processes"] == 2
            # Chunks: seven of them, process 0 solves 0, 2, 4, 6 and process 1
            # the others, merged in another order than one process's. Mesh:
            # each chunk's sums run over two devices. Equal to rounding.
            np.testing.assert_allclose(r[mode]["mean"], one["mean"], rtol=1e-13)
            np.testing.assert_allclose(r[mode]["var"], one["var"], rtol=1e-12)
            np.testing.assert_array_equal(r[mode]["counts"], one["counts"])
