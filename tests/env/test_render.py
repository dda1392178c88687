"""qsne render-world: a PNG of the map, start/goal, robot and scan."""

from qsne_jax.env.render import render_world
from conftest import paper_config


def test_render_world_writes_a_png(tmp_path):
    out = render_world("lab", paper_config(), tmp_path / "lab.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
