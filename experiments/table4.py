"""Table 4 regenerated, like for like: the QSNE policy and the classical stack (global plan +
costmap + DWA + recoveries, ``qsne baseline``) as two local planners on the SAME pose source and
the same paired evaluation trials (keys 10000 + i: the same layouts, start/goal, degradation and
odometry streams for both), office, indoor, outdoor and parking, standard degradation.

Pose sources (``--sources``), each one row per world with both planners on it:
  true         the simulator's pose (policy: env.localisation "true"; stack: the same, through
               baseline.localisation "env", which is the oracle);
  amcl_<s>     the jitted particle filter on the static map fed the drifting wheel odometry and
               the degraded scan (sim/localiser.py), settings s = paper (100 particles, z_hit
               0.05) or nav2 (Nav2's defaults): env.localisation "amcl" for the policy, and the
               stack reads that same filter of the same env (baseline.localisation "env").
And (``--bindings``) the stack alone on Nav2's own AMCL (the ``amcl`` bindings, host C++, paper
or nav2 settings): the policy's rollout is one jitted program and cannot call them, so these
rows have no policy column.

The policy is the run's (every seed in it; several run folders of one config, seeds trained
separately, are pooled), trained on office only: elsewhere it is a transfer.
It is scored alone (shield off: the headline) and with the safety shield, on the same trials.
Per cell: success with its Wilson 95 % interval, path length and time to goal (successful
trials), collisions per trial; the policy's success minus the stack's by the seed-cluster
bootstrap (``stats.seed_bootstrap``, pairs by trial), Holm over the table's tests; McNemar's
exact test of the same, per seed and pooled (``stats.mcnemar_by_trial``); the stack's failure modes
(halted: timed out with the estimate within 0.3 m of the truth at the end; pose_jump: the
estimate jumped > 0.5 m more than the robot moved in one step; shifted: collided with the
estimate > 0.3 m off at the end); the paper's numbers beside (its Table 4 is the real robot,
10 trials, AMCL with the paper's settings: compare with the amcl_paper rows).

    python experiments/table4.py [--run runs/learn_office_teach20/qsne ...] [--worlds office indoor outdoor parking]
        [--sources true amcl_paper amcl_nav2] [--bindings paper nav2] [--trials 100] [--tag _x]
        [--run-there indoor RUN ... [--run-there parking RUN ...]]

``--run-there WORLD RUN ...`` adds, in WORLD's cells, a policy trained in WORLD (e.g. the QSNE
cells of ``ablate_figure12``), scored on the same trials against the same stack rows beside the
office-trained one: the transfer and the policy trained on the site, each with its own tests.

Writes experiments/results/table4<tag>.json and table4<tag>.md. Resumable: a cell (world and pose
source) that an earlier call with the same run folder and protocol wrote is kept and not run
again, so the table grows a cell at a time and an interrupted call loses one cell at most. Each
cell records the digest of the parameters it scored (``policy_digest``): the run folder retrained
between calls (same config and seeds, another machine) shows as a second digest in the .md.
"""

import argparse
import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from qsne_jax.baselines.run import baseline_summary, run_baseline
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import replace
from qsne_jax.evaluate.run import evaluate_columns, split_columns
from qsne_jax.evaluate.stats import add_holm, fmt_p, fmt_pm, json_ready, mcnemar_by_trial, seed_bootstrap, summarize, wilson
from qsne_jax.train.run_folder import load_runs
from qsne_jax.provenance import provenance


ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
# Table 4 of the paper (real robot, 10 trials each, condition "both"): success %, path m,
# time s, collisions per trial, each (mean, std)
PAPER = {
    "indoor": {"AMCL": ((80, 13), (10.5, 1.4), (50, 7), (0.3, 0.5)), "QSNE": ((85, 8), (9.0, 0.7), (45, 4), (0.1, 0.3))},
    "outdoor": {"AMCL": ((55, 15), (13.5, 2.0), (65, 10), (0.7, 0.6)), "QSNE": ((75, 9), (12.0, 1.0), (55, 5), (0.3, 0.4))},
    "parking": {"AMCL": ((20, 18), (16.5, 2.9), (85, 14), (1.2, 0.9)), "QSNE": ((65, 10), (13.0, 1.3), (70, 7), (0.4, 0.4))},
}
METRICS = ("success", "path_length_m", "time_to_goal_s", "collisions")


def source_env(name: str) -> dict:
    """``--sources`` name -> the env settings of that pose source."""
    if name == "true":
        return {"localisation": "true"}
    kind, _, s = name.partition("_")
    if kind == "amcl" and s in ("paper", "nav2"):
        return {"localisation": "amcl", "amcl": s}
    raise SystemExit(f"unknown pose source {name!r}: true, amcl_paper or amcl_nav2")


def failure_modes(rows: list[dict]) -> dict:
    return dict(
        halted=sum(r["timeout"] and r["loc_error_final_m"] < 0.3 for r in rows),
        pose_jump=sum(r["loc_jump_max_m"] > 0.5 for r in rows),
        shifted=sum(r["collisions"] > 0 and r["loc_error_final_m"] > 0.3 for r in rows),
    )


def digest(params) -> str:
    """sha1 of the parameter leaves (their bytes, in tree order): which training a cell scored."""
    h = hashlib.sha1()
    for leaf in jax.tree.leaves(params):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return h.hexdigest()[:12]


def column(rows: list[dict], extra=()) -> dict:
    return dict(summary=summarize(rows, METRICS + tuple(extra)), success=wilson(sum(r["success"] for r in rows), len(rows)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", nargs="+", default=[str(ROOT / "runs" / "learn_office_teach20" / "qsne")],
                    help="run folder(s) of one config, their seeds pooled")
    ap.add_argument("--worlds", nargs="+", default=["office", "indoor", "outdoor", "parking"])
    ap.add_argument("--sources", nargs="+", default=["true", "amcl_paper", "amcl_nav2"])
    ap.add_argument("--bindings", nargs="*", default=["paper", "nav2"], choices=["paper", "nav2"],
                    help="settings of the stack-only rows on Nav2's AMCL bindings (none: skip them)")
    ap.add_argument("--run-there", nargs="+", action="append", default=[], metavar=("WORLD", "RUN"),
                    help="a policy trained in WORLD (its run folders): scored beside --run's on WORLD's cells")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--tag", default="", help="results go to table4<tag>.json / .md")
    args = ap.parse_args()
    for name in args.sources:  # a bad name fails before anything runs
        source_env(name)
    if bad := [r for r in args.run_there if len(r) < 2 or r[0] not in args.worlds]:
        raise SystemExit(f"--run-there takes a world of --worlds and its run folders: {bad[0]}")
    if len({r[0] for r in args.run_there}) < len(args.run_there):
        raise SystemExit("--run-there: one policy per world")
    enable_compilation_cache()
    cfg_run, seeds, params, update = load_runs(args.run)
    out = dict(command="python experiments/table4.py " + " ".join(sys.argv[1:]),
               policy=dict(run=_rel(args.run), seeds=seeds, update=update),
               protocol=dict(trials=args.trials, trial_keys="10000 + i", condition="both", goals_m="the world's 3-15 m"),
               paper=PAPER, provenance=provenance())
    out_path = RESULTS / f"table4{args.tag}.json"
    old = json.loads(out_path.read_text()) if out_path.exists() else {}
    same = old.get("policy") == out["policy"] and old.get("protocol") == out["protocol"]
    out["cells"] = old.get("cells", {}) if same else {}

    policy_digest = digest(params)
    there = {}  # world -> (its policy's record, config, seeds, params)
    for world, *dirs in args.run_there:
        c, sd, pr, up = load_runs(dirs)
        if c.world.name != world:
            raise SystemExit(f"--run-there {world}: {dirs[0]} was trained on {c.world.name}")
        # the trials come from these sections: the same as the office policy's (its world aside), or no pairing
        same_world = dataclasses.replace(c.world, name=cfg_run.world.name) == cfg_run.world
        diff = [k for k in ("env", "degrade", "lidar", "sim") if getattr(c, k) != getattr(cfg_run, k)]
        if diff or not same_world:
            raise SystemExit(f"--run-there {world}: its {', '.join(diff + ['world'] * (not same_world))} settings "
                             "differ from --run's, so its trials would not be the stack's")
        there[world] = (dict(run=_rel(dirs), seeds=sd, update=up, trained_on=c.world.name, policy_digest=digest(pr)), c, sd, pr)

    def save():
        out["tests"] = [dict(cell=k, column=col, **t) for (k, col), t in seed_tests(out["cells"]).items()]
        out_path.write_text(json.dumps(json_ready(out), indent=1, allow_nan=False))

    def done(key: str) -> bool:
        if key in out["cells"]:
            print(f"{key}: kept from an earlier call", flush=True)
            return True
        return False

    for world in args.worlds:
        wcfg = replace(cfg_run, world={"name": world}, degrade={"condition": "both"})
        for name in args.sources:
            if done(f"{world}/{name}"):
                if world in there:
                    score_there(out["cells"][f"{world}/{name}"], there[world], world, name, args.trials)
                    save()
                continue
            t0 = time.time()
            cfg = replace(wcfg, env=source_env(name))
            cols = split_columns(evaluate_columns(cfg, seeds, params, args.trials))
            t1 = time.time()
            stack = run_baseline(replace(cfg, baseline={"localisation": "env"}), args.trials).rows
            cell = dict(source=name, policy=column(cols["alone"], ("loc_error_mean_m",)),
                        stack=dict(column(stack, ("loc_error_mean_m",)), failure_modes=failure_modes(stack)),
                        policy_vs_stack=mcnemar_by_trial(cols["alone"], stack), policy_digest=policy_digest,
                        policy_wall_s=round(t1 - t0, 1), stack_wall_s=round(time.time() - t1, 1),
                        policy_rows=cols["alone"], stack_rows=stack)
            if "shield" in cols:
                cell["policy_shield"] = column(cols["shield"], ("shield_rate",))
                cell["policy_shield_vs_stack"] = mcnemar_by_trial(cols["shield"], stack)
                cell["policy_shield_rows"] = cols["shield"]
            out["cells"][f"{world}/{name}"] = cell
            if world in there:
                score_there(cell, there[world], world, name, args.trials)
            save()
            print(f"{world}/{name}: policy alone {cell['policy']['success']['rate']:.0%}, stack "
                  f"{cell['stack']['success']['rate']:.0%}, pooled McNemar p {cell['policy_vs_stack']['pooled']['p']:.3g} "
                  f"({time.time() - t0:.0f} s)", flush=True)
        for s in args.bindings:
            if done(f"{world}/nav2_bindings_{s}"):
                continue
            t0 = time.time()
            stack = run_baseline(replace(wcfg, baseline={"localisation": "amcl", "amcl": s}), args.trials).rows
            out["cells"][f"{world}/nav2_bindings_{s}"] = dict(
                source=f"nav2_bindings_{s}", stack=dict(column(stack, ("loc_error_mean_m",)), failure_modes=failure_modes(stack)),
                stack_wall_s=round(time.time() - t0, 1), stack_rows=stack)
            save()
            print(f"{world}/nav2_bindings_{s}: stack {np.mean([r['success'] for r in stack]):.0%} "
                  f"({time.time() - t0:.0f} s)", flush=True)
    save()  # the tests of every cell, kept ones included, before the page that shows them
    (RESULTS / f"table4{args.tag}.md").write_text(markdown(out))


def _rel(runs: list[str]) -> list[str]:
    """Run folders as recorded: relative to the repository where they are in it."""
    return [str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p) for p in (Path(r).absolute() for r in runs)]


def score_there(cell: dict, policy: tuple, world: str, source: str, trials: int) -> None:
    """Adds to ``cell`` (world, pose source) the policy trained in that world, alone and with the
    shield, on the cell's trials against the cell's stack rows; kept if the cell has it already."""
    record, cfg, seeds, params = policy
    if cell.get("there", {}).get("policy") == record:
        return
    t0 = time.time()
    cfg = replace(cfg, world={"name": world}, degrade={"condition": "both"}, env=source_env(source))
    cols = split_columns(evaluate_columns(cfg, seeds, params, trials))
    stack = cell["stack_rows"]
    cell["there"] = dict(policy=record, alone=column(cols["alone"], ("loc_error_mean_m",)), rows=cols["alone"],
                         vs_stack=mcnemar_by_trial(cols["alone"], stack), wall_s=round(time.time() - t0, 1))
    if "shield" in cols:
        cell["there"].update(shield=column(cols["shield"], ("shield_rate",)), shield_rows=cols["shield"],
                             shield_vs_stack=mcnemar_by_trial(cols["shield"], stack))
    print(f"{world}/{source}: policy trained there alone {cell['there']['alone']['success']['rate']:.0%} "
          f"({time.time() - t0:.0f} s)", flush=True)


def seed_tests(cells: dict) -> dict:
    """(cell key, "alone" / "shield") -> the policy minus the stack in success by the seed-cluster
    bootstrap (``stats.seed_bootstrap``), with Holm's p over every such test of the table."""
    out = {}
    for key, c in cells.items():
        t = c.get("there", {})
        for col, rows in (("alone", c.get("policy_rows")), ("shield", c.get("policy_shield_rows")),
                          ("there", t.get("rows")), ("there_shield", t.get("shield_rows"))):
            if rows:
                out[(key, col)] = seed_bootstrap(rows, c["stack_rows"], "success")
    add_holm(list(out.values()))
    return out


def markdown(out: dict) -> str:
    lines = ["# Table 4 regenerated, like for like (experiments/table4.py)", "",
             "Policy: " + ", ".join(f"`{r}`" for r in out['policy']['run']) + f" (seeds {out['policy']['seeds']}, trained on office). "
             f"{out['protocol']['trials']} paired trials per cell (keys 10000 + i), goals at the world's 3-15 m, "
             "standard degradation. Each row runs both local planners on the same pose source. "
             f"Commit {out['provenance']['commit']}, {out['provenance']['machine']['cores']}-core "
             f"{out['provenance']['machine']['cpu']}, {out['provenance']['date_utc']}.", ""]
    there = {}  # world -> the policy trained there, as its cells recorded it
    for key, c in out["cells"].items():
        if "there" in c:
            there.setdefault(key.split("/")[0], c["there"]["policy"])
    lines += [f"Trained on {world}: " + ", ".join(f"`{r}`" for r in pol["run"]) + f" (seeds {pol['seeds']}, update "
              f"{pol['update']}), scored beside the office policy in {world}'s cells." for world, pol in there.items()]
    if there:
        lines.append("")
    lines += ["| world | pose source | planner | success % [Wilson 95 %] | path m | time s | collisions/trial | "
             "pose error m | minus the stack, points [seed-cluster 95 %], Holm p | McNemar p vs stack (pooled; per seed) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    tests = {(t["cell"], t["column"]): t for t in out.get("tests", [])}  # recorded by save()

    def rate(c):
        w = c["success"]
        return f"{100 * w['rate']:.0f} [{100 * w['low']:.0f}, {100 * w['high']:.0f}]"

    for key, c in out["cells"].items():
        world, src = key.split("/")
        planners = []
        if "policy" in c:
            planners.append(("QSNE policy alone", c["policy"], c["policy_vs_stack"], tests.get((key, "alone"))))
        if "policy_shield" in c:
            share = 100 * c["policy_shield"]["summary"]["shield_rate"]["mean"]
            planners.append((f"QSNE policy + shield ({share:.0f} % replaced)", c["policy_shield"],
                             c["policy_shield_vs_stack"], tests.get((key, "shield"))))
        if "there" in c:
            t = c["there"]
            planners.append((f"QSNE trained on {world}, alone", t["alone"], t["vs_stack"], tests.get((key, "there"))))
            if "shield" in t:
                share = 100 * t["shield"]["summary"]["shield_rate"]["mean"]
                planners.append((f"QSNE trained on {world} + shield ({share:.0f} % replaced)", t["shield"],
                                 t["shield_vs_stack"], tests.get((key, "there_shield"))))
        planners.append(("DWA stack", c["stack"], None, None))
        for name, col, test, boot in planners:
            s = col["summary"]
            p = ""
            if test:
                seeds = "; ".join(f"{v['p']:.2g}" for k, v in test.items() if k != "pooled")
                p = f"{test['pooled']['p']:.3g}; {seeds}"
            d = "" if boot is None else (f"{100 * boot['diff']:+.1f} [{100 * boot['ci'][0]:+.1f}, {100 * boot['ci'][1]:+.1f}], "
                                         f"{fmt_p(boot['p_holm'])}")
            loc = fmt_pm(s, "loc_error_mean_m") if "loc_error_mean_m" in s else "-"
            lines.append(f"| {world} | {src} | {name} | {rate(col)} | {fmt_pm(s, 'path_length_m')} | "
                         f"{fmt_pm(s, 'time_to_goal_s')} | {fmt_pm(s, 'collisions', 1, '.2f')} | {loc} | {d} | {p} |")
        if src == "amcl_paper" and world in PAPER:
            for name in ("AMCL", "QSNE"):
                v = PAPER[world][name]
                lines.append(f"| {world} | paper (real robot) | {name} | {v[0][0]} ± {v[0][1]} | {v[1][0]} ± {v[1][1]} | "
                             f"{v[2][0]} ± {v[2][1]} | {v[3][0]} ± {v[3][1]} | | | |")
    if tests:
        lines += ["", "Minus the stack: the policy's success minus the stack's on the same trials, by the seed-cluster "
                  "bootstrap (the policy's seeds drawn, then trials within them; the stack, one deterministic run, "
                  f"pairs by trial), Holm over the table's {len(tests)} such tests. The pooled McNemar test treats the "
                  f"policy's {len(out['policy']['seeds'])} x {out['protocol']['trials']} trials as independent draws; "
                  "the per-seed ones do not."]
    digests = sorted({c["policy_digest"] for c in out["cells"].values() if "policy_digest" in c})
    if len(digests) > 1:
        lines += ["", f"The policy cells come from {len(digests)} trainings of the run folder (same config and seeds; "
                  f"parameter digests {', '.join(digests)}), each cell from one."]
    lines += ["", "The stack's failure modes (halted / pose jump / collided after a shifted pose):", ""]
    for key, c in out["cells"].items():
        f = c["stack"]["failure_modes"]
        lines.append(f"- {key}: {f['halted']} / {f['pose_jump']} / {f['shifted']} of {c['stack']['success']['n']}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
