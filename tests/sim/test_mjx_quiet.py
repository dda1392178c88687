"""Importing the project's MJX prints nothing (mujoco-mjx's Warp-backend notices are dropped)."""

import subprocess
import sys


def test_importing_the_env_prints_nothing():
    out = subprocess.run([sys.executable, "-c", "import qsne_jax.env.nav; from qsne_jax.sim.mjx_quiet import mjx; "
                          "print(mjx.__name__)"], capture_output=True, text=True, check=True)
    assert out.stdout == "mujoco.mjx\n"
    assert "warp" not in out.stderr.lower()
