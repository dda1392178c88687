"""The shipped configs and cache travel with the package: a wheel built from the checkout,
installed into a fresh folder and run from another directory, finds ``qsne.toml`` by name, the
default training config and the semantic cache."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHECK = """
import qsne_jax, qsne_jax.config as c
from qsne_jax.agent.semantic_cache import default_cache_path
assert not qsne_jax.__file__.startswith(ROOT), qsne_jax.__file__
cfg = c.load_config("qsne.toml")
assert cfg.agent.encoder == "pqc" and c.load_config("qsne").ppo.total_steps == 2_000_000 and c.load_config("paper").ppo.epochs == 10
assert default_cache_path().is_file()
print("ok")
"""


def _run_outside(site: Path, cwd: Path) -> None:
    code = f"ROOT = {str(ROOT)!r}\n" + CHECK
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
                         capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def _source_copy(dst: Path) -> Path:
    """The tracked files of the checkout (setuptools writes build/ and egg-info into the tree it
    builds, so it builds a copy)."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        src, out = ROOT / f, dst / f
        out.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            out.symlink_to(os.readlink(src))
        elif src.is_file():
            shutil.copy2(src, out)
    return dst


def test_wheel_and_install_from_a_folder_outside_the_checkout(tmp_path):
    src = _source_copy(tmp_path / "src")
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels),
                    str(src)], check=True, capture_output=True, text=True)
    (wheel,) = wheels.glob("qsne_jax-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "qsne_jax/configs/qsne.toml" in names and "qsne_jax/configs/paper.toml" in names
    assert "qsne_jax/data/semantic_cache.npz" in names
    # the wheel, installed
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, text=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _run_outside(site, elsewhere)
    # pip install . (from the source folder, not via a prebuilt wheel)
    site2 = tmp_path / "site2"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q", "--target",
                    str(site2), str(src)], check=True, capture_output=True, text=True)
    _run_outside(site2, elsewhere)
