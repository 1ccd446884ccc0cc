#!/usr/bin/env python3
"""Learning on gymnasium environments (docs/gymnasium.md, "Learning"), 10 seeds.

    launch/setup-gymnasium.sh
    nice -n 5 python3 launch/experiments/gym_learning.py cartpole [--seeds 10] [--set K=V ...]

Subcommands: cartpole, acrobot, pendulum (GP-REINFORCE E = 4 and REINFORCE E = 20),
mountaincar. Every run is `gprl run PRESET --inprocess --seed S` with the `--set`
overrides, two at a time (the machine has 2 cores); its output directory stays under
runs/gym-learning/TAG/seedS and a run whose summary.json exists is not repeated (TAG names
the overrides). Each prints one Markdown row per seed set against the issue's targets.
"""

import argparse
import csv
import hashlib
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "gprl"
RUNS = ROOT / "runs" / "gym-learning"


def run_dir(preset, sets):
    tag = preset + ("-" + hashlib.sha1(" ".join(sets).encode()).hexdigest()[:8] if sets else "")
    return RUNS / tag


def run(preset, seed, budget, sets, stop=None):
    """Run one training (unless already done) and return its metrics rows.

    `stop(row)`, when given, ends the run at the first metrics row it holds true for (the
    rows so far are kept and `stopped` is written beside them): a screening run that has
    already failed its target need not finish.
    """
    out = run_dir(preset, sets) / f"seed{seed}"
    if not ((out / "summary.json").exists() or (stop and (out / "stopped").exists())):
        command = [str(BINARY), "run", preset, "--inprocess", "--seed", str(seed),
                   "--out", str(out)] + budget
        for kv in sets:
            command += ["--set", kv]
        if out.exists():
            # An unfinished run (stopped by --screen, or killed): run it again from scratch.
            command.append("--overwrite")
        print(" ".join(command[1:]), file=sys.stderr, flush=True)
        (out / "stopped").unlink(missing_ok=True)
        child = subprocess.Popen(["nice", "-n", "5"] + command, stdout=subprocess.DEVNULL)
        stopped = False
        while child.poll() is None:
            time.sleep(1)
            if stop and any(stop(r) for r in read_rows(out)):
                child.kill()
                child.wait()
                (out / "stopped").write_text("")
                stopped = True
        if child.returncode != 0 and not stopped:
            raise SystemExit(f"{' '.join(command)}: exit status {child.returncode}")
    return read_rows(out)


def read_rows(out):
    """The complete rows of `out/metrics.csv` (none before it exists)."""
    try:
        with open(out / "metrics.csv") as f:
            lines = f.read().splitlines(keepends=True)
    except FileNotFoundError:
        return []
    complete = [line for line in lines if line.endswith("\n")]
    return list(csv.DictReader(complete))


def runs(preset, seeds, budget, sets, jobs=2, stop=None, first=1):
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(lambda s: run(preset, s, budget, sets, stop),
                             range(first, first + seeds)))


def evaluations(rows, key="episodes"):
    """[(episodes or updates, env_steps, greedy mean return)] of the rows with an evaluation."""
    return [(int(r[key]), int(r["env_steps"]), float(r["eval_mean_return"]))
            for r in rows if r["eval_mean_return"]]


def at(evals, count):
    """The evaluation at exactly `count` (the cadence must hit it)."""
    for c, steps, ret in evals:
        if c == count:
            return ret, steps
    raise SystemExit(f"no evaluation at {count}: set evaluation.every to divide it")


def first_reaching(evals, level):
    """(count, env steps) of the first evaluation at or above `level`, else None."""
    return next(((c, s) for c, s, r in evals if r >= level), None)


def command_line(preset, budget, sets):
    return " ".join(["gprl run", preset, "--inprocess", "--seed S"] + budget
                    + [f"--set {kv}" for kv in sets])


def cartpole(args):
    preset, budget = "gym-cartpole-gp-q", ["--episodes", "200"]
    per_seed = [evaluations(r) for r in runs(preset, args.seeds, budget, args.set)]
    at50 = [at(e, 50)[0] for e in per_seed]
    at100 = [at(e, 100)[0] for e in per_seed]
    at200 = [at(e, 200)[0] for e in per_seed]
    first = [first_reaching(e, 500) for e in per_seed]
    # "500 by episode N": reached at some evaluation up to N and still there at N.
    by200 = sum(1 for e in per_seed if at(e, 200)[0] >= 500)
    by50 = sum(1 for e in per_seed if at(e, 50)[0] >= 500)
    steps50 = [at(e, 50)[1] for e in per_seed]
    drops = [min(r for c, _, r in e if c >= f[0]) if f else None for e, f in zip(per_seed, first)]
    print("| @50 mean (worst) | @100 mean (worst) | @200 mean (worst) | 500 @50 | 500 @200 "
          "| first 500 (episode) median | worst after first 500 | env steps @50 | command |")
    print("|---|---|---|---|---|---|---|---|---|")
    firsts = [f[0] for f in first if f]
    print(f"| {statistics.fmean(at50):.1f} ({min(at50):.0f}) | {statistics.fmean(at100):.1f} "
          f"({min(at100):.0f}) | {statistics.fmean(at200):.1f} ({min(at200):.0f}) | "
          f"{by50}/{args.seeds} | {by200}/{args.seeds} | "
          f"{statistics.median(firsts) if firsts else '-'} ({len(firsts)} seeds) | "
          f"{min(d for d in drops if d is not None) if firsts else '-'} | "
          f"{statistics.fmean(steps50):.0f} | `{command_line(preset, budget, args.set)}` |")
    print("per seed @50/@100/@200:", list(zip(at50, at100, at200)), file=sys.stderr)


def acrobot(args):
    preset, budget = "gym-acrobot-gp-q", ["--episodes", "100"]
    per_seed = [evaluations(r) for r in runs(preset, args.seeds, budget, args.set)]
    at50 = [at(e, 50)[0] for e in per_seed]
    at100 = [at(e, 100)[0] for e in per_seed]
    steps = [at(e, 100)[1] for e in per_seed]
    print("| @50 mean (worst) | @100 mean (worst, best) | ≥ −100 @100 | ≥ −80 @100 "
          "| env steps @100 | command |")
    print("|---|---|---|---|---|---|")
    print(f"| {statistics.fmean(at50):.1f} ({min(at50):.0f}) | {statistics.fmean(at100):.1f} "
          f"({min(at100):.0f}, {max(at100):.0f}) | {sum(r >= -100 for r in at100)}/{args.seeds} "
          f"| {sum(r >= -80 for r in at100)}/{args.seeds} | {statistics.fmean(steps):.0f} "
          f"| `{command_line(preset, budget, args.set)}` |")
    print("per seed @100:", at100, file=sys.stderr)


def pendulum(args):
    print("| method | reached 950 | gradient steps median (worst) | env steps median (worst) "
          "| command |")
    print("|---|---|---|---|---|")
    medians = {}
    for name, preset, steps, seeds in [
            ("GP-REINFORCE E = 4", "gym-inverted-pendulum-gp-reinforce", 50, args.seeds),
            ("REINFORCE E = 20", "gym-inverted-pendulum-reinforce", 50,
             args.baseline_seeds or args.seeds)]:
        # Evaluate after every gradient step, so "first reaching 950" is exact.
        sets = ["evaluation.every=1"] + (args.set if preset.endswith("gp-reinforce") else [])
        budget = ["--steps", str(steps)]
        per_seed = [evaluations(r, "step") for r in runs(preset, seeds, budget, sets)]
        first = [first_reaching(e, 950) for e in per_seed]
        hit = [f for f in first if f]
        g = [f[0] for f in hit]
        s = [f[1] for f in hit]
        medians[name] = statistics.median(s) if s else None
        print(f"| {name} | {len(hit)}/{seeds} | "
              f"{statistics.median(g) if g else '-'} ({max(g) if g else '-'}) | "
              f"{statistics.median(s) if s else '-'} ({max(s) if s else '-'}) | "
              f"`{command_line(preset, budget, sets)}` |")
        print(name, "first 950:", first, file=sys.stderr)
    a, b = medians.values()
    if a and b:
        print(f"\nenv-step ratio (REINFORCE E=20 / GP-REINFORCE E=4, medians): {b / a:.1f}")


def mountaincar(args):
    preset, budget = args.preset or "gym-mountaincar-gp-q", ["--episodes", "500"]
    limit = 110

    def over(row):
        """An evaluation from episode 50 on needing more than `limit` greedy steps."""
        return (bool(row["eval_mean_steps"]) and int(row["episodes"]) >= 50
                and float(row["eval_mean_steps"]) > limit)

    stop = over if args.screen else None
    results = runs(preset, args.seeds, budget, args.set, args.jobs, stop, args.first_seed)
    # (episodes, greedy steps) of every evaluation from 50 to 500 (a capped episode counts
    # its 200 steps).
    per_seed = [[(int(r["episodes"]), float(r["eval_mean_steps"])) for r in rows
                 if r["eval_mean_steps"] and 50 <= int(r["episodes"]) <= 500] for rows in results]
    complete = [e and e[-1][0] == 500 for e in per_seed]
    passed = [c and all(s <= limit for _, s in e) for c, e in zip(complete, per_seed)]
    first_over = [next((c for c, s in e if s > limit), None) for e in per_seed]
    whole = [e for c, e in zip(complete, per_seed) if c]
    worst = [max(s for _, s in e) for e in whole]
    overs = sum(s > limit for e in whole for _, s in e)
    final = [e[-1][1] for e in whole]
    failures = ", ".join(f"{seed}: {c}" for seed, c in enumerate(first_over, args.first_seed)
                         if c)
    # Env steps at episodes 50 and 500 (means over the seeds that got there).
    env_steps = {at: [int(r["env_steps"]) for rows in results for r in rows
                      if int(r["episodes"]) == at] for at in (50, 500)}
    steps = " / ".join(f"{statistics.fmean(v) / 1000:.1f}k" if v else "-"
                       for v in env_steps.values())
    print(f"| seeds ≤ {limit} at every evaluation, 50–500 | first evaluation > {limit} "
          "(seed: episode) | worst evaluation per seed: min–max (mean) | evaluations > "
          f"{limit} | greedy steps @500 (mean) | env steps @50 / @500 (mean) | command |")
    print("|---|---|---|---|---|---|---|")
    mean_final = f"{statistics.fmean(final):.1f}" if len(whole) == len(per_seed) else "-"
    summary = (f"{min(worst):.1f}–{max(worst):.1f} ({statistics.fmean(worst):.1f})"
               if len(whole) == len(per_seed)
               else "(screened: runs stopped at their first failure)")
    print(f"| {sum(passed)}/{args.seeds} | {failures or '-'} | {summary} | "
          f"{overs if len(whole) == len(per_seed) else '-'} | "
          f"{mean_final} | {steps} | "
          f"`{command_line(preset, budget, args.set)}` |")
    print("per seed worst:", worst, file=sys.stderr)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("env", choices=["cartpole", "acrobot", "pendulum", "mountaincar"])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=1,
                        help="mountaincar: run seeds FIRST … FIRST + SEEDS − 1")
    parser.add_argument("--set", action="append", default=[], help="KEY=VALUE override")
    parser.add_argument("--baseline-seeds", type=int,
                        help="pendulum: seeds of REINFORCE E = 20 (default: --seeds)")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time")
    parser.add_argument("--screen", action="store_true",
                        help="mountaincar: stop each run at its first evaluation over 110 "
                        "steps from episode 50 (for a quick pass/fail over seeds)")
    parser.add_argument("--preset", help="mountaincar: mc-gp-q (the built-in car, bit-identical "
                        "to MountainCar-v0 with env.max_steps=200) instead of gym-mountaincar-gp-q")
    args = parser.parse_args()
    globals()[args.env](args)


if __name__ == "__main__":
    main()
