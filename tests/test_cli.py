"""The qsne command end to end: worlds, a training run stopped by Ctrl-C (checkpoint + valid
MCAP), resume, eval and inspect on it."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from qsne_jax.cli import main

ROOT = Path(__file__).resolve().parent.parent


# A shell's background job inherits SIGINT ignored, and Python then never raises
# KeyboardInterrupt: the child restores the default handler itself, so the Ctrl-C drill works
# however pytest was started (a preexec_fn would fork the multithreaded JAX process).
_CHILD = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
          "sys.argv[0] = 'qsne'; runpy.run_module('qsne_jax.cli', run_name='__main__')")


def _qsne(*args, **kw):
    env = dict(os.environ, QSNE_JAX_CACHE=str(ROOT / ".jax_cache"))
    return subprocess.Popen([sys.executable, "-c", _CHILD, *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def test_worlds_lists_every_world(capsys):
    assert main(["worlds"]) == 0
    out = capsys.readouterr().out
    for name in ("office", "construction", "agriculture", "inspection", "indoor", "outdoor", "parking", "lab"):
        assert name in out


def test_bad_config_key_exits_2(capsys):
    assert main(["train", "--set", "ppo.lrate=1"]) == 2
    assert "unknown config key 'ppo.lrate'" in capsys.readouterr().err


@pytest.mark.parametrize("argv,why", [
    (["train", "--set", "world.name=mars"], "world.name = 'mars': unknown world; valid worlds: office"),
    (["train", "--set", "ppo.total_steps=-5"], "ppo.total_steps = -5 is out of range"),
    (["train", "--set", "degrade.p_drop=1.5"], "degrade.p_drop = 1.5 is out of range"),
    (["train", "--set", "ppo.num_envs=30"], "ppo.num_envs (30) must be divisible by ppo.num_minibatches (8)"),
    (["inspect", "TEXT"], "not an MCAP file"),
    (["inspect", "nosuch.mcap"], "nosuch.mcap: no such file"),
    (["inspect", "."], "no train.mcap or train_resumed_*.mcap in this folder"),
    (["cache-info", "CORRUPT"], "cannot be read as an .npz"),
])
def test_bad_input_is_one_line_and_exit_2(argv, why, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "TEXT").write_text("hello\n")
    (tmp_path / "CORRUPT").write_bytes(bytes(range(256)))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"qsne: {argv[0]}: ") and why in err and "\n" not in err, err
    assert not (tmp_path / "runs").exists()  # nothing written for a refused run


def test_version_is_the_installed_package_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"qsne {version('qsne_jax')}"


def test_cache_info_without_a_path_describes_the_packaged_cache(capsys):
    assert main(["cache-info"]) == 0
    assert "qsne_jax/data/semantic_cache.npz" in capsys.readouterr().out


def test_ctrl_c_checkpoints_then_resume_eval_inspect(tmp_path, tiny_train):
    cfg = tmp_path / "tiny.toml"
    sections: dict[str, dict[str, str]] = {}
    for kv in tiny_train + ["ppo.total_steps=100000"]:  # long enough that only Ctrl-C stops it
        key, value = kv.split("=")
        sec, name = key.split(".")
        sections.setdefault(sec, {})[name] = value if value.replace(".", "").isdigit() else f'"{value}"'
    cfg.write_text("".join(f"[{s}]\n" + "".join(f"{k} = {v}\n" for k, v in kv.items()) for s, kv in sections.items()))
    run = tmp_path / "run"
    proc = _qsne("train", "--config", str(cfg), "--out", str(run))
    deadline = time.time() + 600
    while not (run / "checkpoints" / "ckpt_2.npz").exists():
        assert proc.poll() is None, proc.stdout.read()
        assert time.time() < deadline, "no checkpoint within 10 minutes"
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert "interrupted" in out
    ckpts = sorted((run / "checkpoints").glob("ckpt_*.npz"))
    assert ckpts
    from qsne_jax.logs.mcap_read import format_inspect

    assert "RECOVERED" not in format_inspect(run / "train.mcap")  # finished on Ctrl-C
    assert main(["inspect", str(run / "train.mcap")]) == 0
    assert main(["eval", str(run), "--trials", "2"]) == 0
    assert (run / "eval_lab.json").exists() and (run / "eval_lab.mcap").stat().st_size > 0
    import json

    ev = json.loads((run / "eval_lab.json").read_text())  # strict JSON: no bare NaN
    # the defaults fuse scans, so both columns: the policy alone and the policy + shield
    assert ev["summary_shield"] is not None and ev["band"] == "short" and ev["start_goal_m"] == [3.0, 15.0]
    assert len(ev["rows"]) == 4 and sorted(r["shield"] for r in ev["rows"]) == [False, False, True, True]
    # --record N: the first N trials of the first seed go to the MCAP log, no more
    from qsne_jax.logs.mcap_read import McapLogReader

    assert main(["eval", str(run), "--trials", "2", "--record", "1", "--out", str(tmp_path / "ev1")]) == 0
    assert len(list(McapLogReader(tmp_path / "ev1" / "eval_lab.mcap").iter_messages("/eval/episode"))) == 1
    assert len(list(McapLogReader(run / "eval_lab.mcap").iter_messages("/eval/episode"))) == 2
    # --corrector: a scan corrector's output on the recorded stream is its /scan_corrected
    import jax

    from qsne_jax.agent import scan_corrector

    cparams = scan_corrector.init(jax.random.PRNGKey(5))
    scan_corrector.save(tmp_path / "corr.npz", cparams, {})
    assert main(["eval", str(run), "--trials", "1", "--record", "1", "--corrector", str(tmp_path / "corr.npz"),
                 "--out", str(tmp_path / "ev2")]) == 0
    (ep,) = McapLogReader(tmp_path / "ev2" / "eval_lab.mcap").episodes()
    want, kept = scan_corrector.correct_stream(cparams, ep["noisy_m"], ep["cmd_vel"], 0.1)
    np.testing.assert_allclose(ep["corrected_m"], want, rtol=1e-6, atol=1e-5)
    np.testing.assert_array_equal(ep["corrected_kept"], kept)
    assert json.loads((tmp_path / "ev2" / "eval_lab.json").read_text())["scan_corrected"].endswith("corr.npz")
    assert main(["eval", str(run), "--corrector", str(tmp_path / "none.npz")]) == 2


def test_every_subcommand_has_a_description_examples_and_help_on_every_argument():
    import argparse

    from qsne_jax import cli

    ap = cli._parser()
    (sub,) = [a for a in ap._actions if isinstance(a, argparse._SubParsersAction)]
    assert set(sub.choices) == set(cli.EXAMPLES)
    for name, p in sub.choices.items():
        assert p.description and f"qsne {name}" in p.epilog, name
        for a in p._actions:
            if not isinstance(a, argparse._HelpAction):
                assert a.help, f"qsne {name}: {a.option_strings or a.dest} has no help"
        for example in cli.EXAMPLES[name]:  # every example parses
            argv = example.split("#")[0].split()[1:]
            argv = [x if x not in ("RUN", "RUN/train.mcap", "RUN/eval_office.mcap") else "runs/x" for x in argv]
            assert ap.parse_args(argv).command == name, example
