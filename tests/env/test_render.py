"""qsne render-world: a PNG of the map, start/goal, robot and scan, with each of them drawn."""

import numpy as np

from qsne_jax.cli import main


def _pixels_near(img: np.ndarray, rgb, tol=0.08) -> int:
    return int((np.abs(img[..., :3] - np.asarray(rgb)).max(-1) < tol).sum())


def test_render_world_command_draws_the_map_robot_goal_and_scans(tmp_path):
    import matplotlib.colors as mc
    import matplotlib.image as mpimg

    out = tmp_path / "lab.png"
    assert main(["render-world", "lab", "--out", str(out)]) == 0
    img = mpimg.imread(out)
    assert img.shape[0] > 500 and img.shape[1] > 1000
    # the robot (gold), the goal star (green) and both scans (blue clean, red degraded), in both panels
    for colour, least in (("gold", 200), ("tab:green", 100), ("tab:blue", 200), ("tab:red", 100)):
        assert _pixels_near(img, mc.to_rgb(colour)) > least, colour
    # the occupancy grid: dark obstacle cells as well as light free space
    grey = img[..., :3].mean(-1)
    assert (grey < 0.45).mean() > 0.005 and (grey > 0.9).mean() > 0.3
