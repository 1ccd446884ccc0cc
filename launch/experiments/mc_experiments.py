#!/usr/bin/env python3
"""Mountain-car experiments of docs/mountain-car.md, run with the release binary.

    cargo build --release
    nice -n 10 python3 launch/experiments/mc_experiments.py comparison --seeds 10
    nice -n 10 python3 launch/experiments/mc_experiments.py ablation --seeds 5
    nice -n 10 python3 launch/experiments/mc_experiments.py targets --seeds 10

Every run is `gprl run PRESET --inprocess` with `--set` overrides; its output directory
(config.toml, metrics.csv, summary.json) stays under `runs/mc-experiments/`, and a run
whose summary already exists is not repeated. Each subcommand prints a Markdown table.

Convergence (the paper's comparison): the first episode after which the 10-episode moving
average of the greedy evaluation's steps stays within 10% of its final value.
"""

import argparse
import csv
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "gprl"
RUNS = ROOT / "runs" / "mc-experiments"


def run(preset, seed, episodes, sets, tag):
    """Run one training (unless already done) and return its metrics rows."""
    out = RUNS / tag / f"seed{seed}"
    if not (out / "summary.json").exists():
        command = [str(BINARY), "run", preset, "--inprocess", "--seed", str(seed),
                   "--episodes", str(episodes), "--out", str(out)]
        for key, value in sets.items():
            command += ["--set", f"{key}={value}"]
        print(" ".join(command[1:]), file=sys.stderr, flush=True)
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    with open(out / "metrics.csv") as f:
        return list(csv.DictReader(f))


def greedy_curve(rows):
    """{episodes: greedy mean steps} of the rows that carry an evaluation."""
    return {int(r["episodes"]): float(r["eval_mean_steps"]) for r in rows if r["eval_mean_steps"]}


def convergence(steps, window=10, tolerance=0.10):
    """(episode, final value): the first episode after which the moving average stays
    within `tolerance` of its final value."""
    averages = [statistics.fmean(steps[max(0, i + 1 - window):i + 1]) for i in range(len(steps))]
    final = averages[-1]
    converged = len(steps)
    for i in range(len(steps) - 1, -1, -1):
        if abs(averages[i] - final) > tolerance * final:
            break
        converged = i + 1
    return converged, final


def mean_sd(values):
    mean = statistics.fmean(values)
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{mean:.1f} ± {sd:.1f}"


def comparison(args):
    """The paper's comparison on mountain-car-paper: tabular Q vs GP-Q, greedy steps
    evaluated after every episode from the fixed start."""
    methods = [
        ("Tabular Q (20×12 grid)", "paper-mc-tabular-q", {}, "61 episodes, 358 steps"),
        ("GP-Q (this project's defaults)", "paper-mc-gp-q", {}, "146 episodes, 171 steps"),
    ]
    print(f"| method | converged (episode) | final 10-episode average (greedy steps) | "
          f"greedy steps at {args.episodes} | paper |")
    print("|---|---|---|---|---|")
    for name, preset, sets, paper in methods:
        episodes, finals, lasts = [], [], []
        for seed in range(args.seeds):
            rows = run(preset, seed, args.episodes, {**sets, "evaluation.every": 1},
                       f"comparison/{preset}")
            curve = greedy_curve(rows)
            steps = [curve[e] for e in sorted(curve)]
            converged, final = convergence(steps)
            episodes.append(converged)
            finals.append(final)
            lasts.append(steps[-1])
        print(f"| {name} | {mean_sd(episodes)} | {mean_sd(finals)} | {mean_sd(lasts)} | {paper} |",
              flush=True)


# The ablation: the paper as written, then one addition after another.
AS_WRITTEN = {
    "algorithm.return_steps": 1,
    "algorithm.forgetting": 1.0,
    "algorithm.backward_replay": "false",
    "algorithm.action_kernel": "independent",
    "algorithm.epsilon": 0.01,
}
ADDITIONS = [
    ("paper as written (m = 1, no forgetting, no replay, independent actions, ε₀ = 0.01)", {}),
    ("+ forgetting λ = 0.99", {"algorithm.forgetting": 0.99}),
    ("+ m = 5", {"algorithm.return_steps": 5}),
    ("+ backward replay", {"algorithm.backward_replay": "true"}),
    ("+ correlated action kernel", {"algorithm.action_kernel": "correlated"}),
    ("+ ε = 0 (optimistic prior only) = defaults", {"algorithm.epsilon": 0.0}),
]
VARIANCE_EXPLORATION = [
    ("defaults, exploration UCB β = 0.5", {"algorithm.exploration": "ucb", "algorithm.ucb_bonus": 0.5}),
    ("defaults, exploration UCB β = 2", {"algorithm.exploration": "ucb", "algorithm.ucb_bonus": 2.0}),
    ("defaults, exploration Thompson", {"algorithm.exploration": "thompson"}),
]


def ablation(args):
    """Greedy steps at 50 and 100 episodes on both cars, additions applied cumulatively;
    then the variance-driven exploration modes on top of the defaults."""
    for preset in ["mc-gp-q", "paper-mc-gp-q"]:
        print(f"\n`{preset}` (mean ± sd over {args.seeds} seeds)\n")
        print("| setting | greedy steps at 50 | greedy steps at 100 |")
        print("|---|---|---|")
        sets = dict(AS_WRITTEN)
        rows_spec = []
        for label, change in ADDITIONS:
            sets = {**sets, **change}
            rows_spec.append((label, dict(sets)))
        for label, change in VARIANCE_EXPLORATION:
            rows_spec.append((label, change))
        for index, (label, sets) in enumerate(rows_spec):
            at50, at100 = [], []
            for seed in range(args.seeds):
                rows = run(preset, seed, 100, {**sets, "evaluation.every": 50},
                           f"ablation/{preset}/{index}")
                curve = greedy_curve(rows)
                at50.append(curve[50])
                at100.append(curve[100])
            print(f"| {label} | {mean_sd(at50)} | {mean_sd(at100)} |", flush=True)


def targets(args):
    """The defaults on both cars: greedy steps at 10, 20, …, 100 episodes."""
    for preset in ["mc-gp-q", "paper-mc-gp-q"]:
        curves = [greedy_curve(run(preset, seed, 100, {"evaluation.every": 10}, f"targets/{preset}"))
                  for seed in range(args.seeds)]
        print(f"\n`{preset}`, greedy steps (mean ± sd over {args.seeds} seeds)\n")
        print("| episodes | " + " | ".join(str(e) for e in range(10, 101, 10)) + " |")
        print("|---" * 11 + "|")
        print("| greedy steps | " + " | ".join(mean_sd([c[e] for c in curves])
                                            for e in range(10, 101, 10)) + " |", flush=True)
        walls = [json.loads((RUNS / f"targets/{preset}" / f"seed{s}" / "summary.json").read_text())
                 for s in range(args.seeds)]
        print(f"\nworst seed at 100: {max(c[100] for c in curves):.1f}; "
              f"mean wall time {statistics.fmean(w['wall_s'] for w in walls):.1f} s per run "
              f"(10 evaluations included)")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", choices=["comparison", "ablation", "targets"])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=300, help="training episodes (comparison)")
    args = parser.parse_args()
    if not BINARY.exists():
        sys.exit(f"{BINARY} is missing: run `cargo build --release` first")
    {"comparison": comparison, "ablation": ablation, "targets": targets}[args.experiment](args)


if __name__ == "__main__":
    main()
