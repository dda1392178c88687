"""qsne map end to end (mapping/pipeline.py and mapping/record.py, the paper's mapping
experiment) on one scripted lab route: the clean stream maps better than the degraded one, the
true poses better than drifting odometry, the pose errors are what the pose modes are, and the
outputs are strict JSON plus the maps."""

import json

import numpy as np

from qsne_jax.cli import main


def test_map_command_on_one_lab_route(tmp_path):
    assert main(["map", "--world", "lab", "--trials", "1", "--pose-modes", "gt", "odom", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "map_lab.json").read_text()
    doc = json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"bare {c} in the JSON")))
    s = {k: v["summary"] for k, v in doc["summary"].items()}
    acc = {k: v["accuracy"]["mean"] for k, v in s.items()}
    assert set(acc) == {f"{s}|{m}" for s in ("raw", "fused", "agreeing", "clean") for m in ("gt", "odom")}
    # the clean stream is near perfect on the true poses; degradation and drift each cost; the
    # fused scan (no learning) fills the dropped rays, so it maps more of the surface than the
    # raw one (its F1 is not higher: its outliers mark cells too)
    assert acc["clean|gt"] > 0.9 and acc["clean|gt"] > acc["raw|gt"] + 0.1
    comp = {k: v["completeness"]["mean"] for k, v in s.items()}
    assert comp["clean|gt"] > comp["fused|gt"] > comp["raw|gt"] + 0.1
    # keeping only the degraded rays that agree with the fused scan drops the noisy ones: fewer
    # hits, but in the right cells
    assert acc["agreeing|gt"] > acc["raw|gt"] + 0.05
    assert 0.4 < doc["scan_coverage"]["raw"] < 0.6  # half the rays survive the dropout
    assert acc["raw|gt"] > acc["raw|odom"] and acc["clean|gt"] > acc["clean|odom"]
    pe = {k: v["pose_error"] for k, v in doc["summary"].items()}
    assert pe["raw|gt"]["trans_m"] == 0.0 and pe["raw|odom"]["final_trans_m"] > 0.05
    assert doc["collisions_per_trial"] == [0]  # the scripted route keeps clear
    maps = np.load(tmp_path / "map_lab.npz")
    assert maps["gt"].shape == maps["clean|gt"].shape and maps["path"].shape[1] >= 2


def test_agreeing_stream_by_hand():
    """A degraded ray is kept iff it and the fused ray are readings (>= 0) within TOL_M."""
    from qsne_jax.agent.scan_corrector import TOL_M
    from qsne_jax.mapping.pipeline import agreeing_stream

    noisy = np.array([[2.0, 2.0, -1.0, 5.0, 3.0, 0.0]], np.float32)
    fused = np.array([[2.0 + 0.5 * TOL_M, 2.0 + 2 * TOL_M, 2.0, -1.0, 3.0 - 0.9 * TOL_M, 0.0]], np.float32)
    np.testing.assert_array_equal(agreeing_stream(noisy, fused), [[2.0, -1.0, -1.0, -1.0, 3.0, 0.0]])
