"""The README's Python blocks run as written: in order, in one fresh process
(as a reader pasting them into one session would), from an empty folder."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```", README.read_text(), re.M | re.S)


def test_readme_has_python_blocks():
    assert len(BLOCKS) >= 8, len(BLOCKS)


@pytest.mark.slow
def test_readme_blocks_run(tmp_path):
    script = "\n\n".join(
        f"# README block {k}\n{block}" for k, block in enumerate(BLOCKS, 1)
    )
    script += "\nprint('README blocks ran')\n"
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["MPLBACKEND"] = "Agg"
    out = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    assert out.stdout.strip().endswith("README blocks ran")
    assert (tmp_path / "results" / "quarter-car" / "report.md").exists()
