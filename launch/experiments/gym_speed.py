#!/usr/bin/env python3
"""Env-steps/s of gymnasium environments: gprl in process, gprl as services, gymnasium's
AsyncVectorEnv, and a bare Python loop, measured interleaved in one run (docs/gymnasium.md,
"Speed").

    .venv-gymnasium/bin/python launch/experiments/gym_speed.py [--repeats 3]

Run it with the Python of gprl's gymnasium virtual environment (launch/setup-gymnasium.sh
makes it and target/release/gprl). Every variant acts with the same trivial policy: an
action drawn from N(0, 0.5²) per component, clipped to the action space (for gprl:
REINFORCE's linear Gaussian policy with zero weights and a learning rate of 1e-12, so it
never moves; gprl's rate counts the env-steps its simulators delivered to the learner,
including any it received beyond its target). Every variant counts transitions: gymnasium's
vector envs reset in the same step (AutoresetMode.SAME_STEP), as gprl's simulators do.

The classic-control env is Pendulum-v1: the trivial policy goes through REINFORCE, which
takes Box actions (CartPole's are Discrete).

Layouts for W workers and K environments per worker:
- gprl services: W simulator processes hosting K envs each, W worker processes, a learner.
- gprl in process: one process, W envs stepped one episode after another (K has no meaning).
- async W*K: gymnasium.make_vec(id, W*K, vectorization_mode="async"), one subprocess per env:
  what a Python user gets from gymnasium's own API for W*K envs.
- async W x K: AsyncVectorEnv over W subprocesses, each stepping K envs (a SyncVectorEnv
  behind a thin Env): gprl's own layout, the same number of processes and envs.
- bare loop: env.step in a Python for-loop, one env, one process; gprl's per-step overhead
  is 1/rate(in process) - 1/rate(bare).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

SIGMA = 0.5
TICK = os.sysconf("SC_CLK_TCK")


def cpu_of(pids):
    """User + system CPU seconds of the live processes `pids`, from /proc."""
    total = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        total += int(fields[11]) + int(fields[12])
    return total / TICK


def tree(root):
    """`root` and its live descendants."""
    children = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (FileNotFoundError, ProcessLookupError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, []))
    return found


def actions(space, n, rng):
    """A batch of n trivial-policy actions for `space` (Box: Gaussian, clipped; Discrete: uniform)."""
    if isinstance(space, gym.spaces.Discrete):
        return space.start + rng.integers(0, space.n, size=n)
    raw = rng.normal(0.0, SIGMA, size=(n,) + space.shape)
    return np.clip(raw, space.low, space.high).astype(space.dtype)


def bare_loop(env_id, seconds):
    """(steps/s, mean episode length) of env.step in a plain loop."""
    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    steps, episodes = 0, 0
    batch = actions(env.action_space, 4096, rng)
    start, cpu = time.perf_counter(), time.process_time()
    deadline = start + seconds
    while True:
        for action in batch:
            _, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                episodes += 1
                env.reset()
        if time.perf_counter() > deadline:
            break
    rate = steps / (time.perf_counter() - start)
    per_cpu = steps / (time.process_time() - cpu)
    env.close()
    return rate, per_cpu, steps / max(episodes, 1)


class BatchOfEnvs(gym.Env):
    """K environments stepped in one process, seen by AsyncVectorEnv as one env."""

    def __init__(self, env_id, k):
        self.inner = SyncVectorEnv(
            [lambda: gym.make(env_id) for _ in range(k)],
            autoreset_mode=AutoresetMode.SAME_STEP,
        )
        self.observation_space = self.inner.observation_space
        self.action_space = self.inner.action_space

    def reset(self, *, seed=None, options=None):
        return self.inner.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, _ = self.inner.step(action)
        # The per-env rewards and endings travel back too (as gprl's reports carry them),
        # packed in one bytes object: AsyncVectorEnv merges an info value per sub-env.
        ends = np.stack([reward, terminated, truncated]).tobytes()
        return obs, float(reward.sum()), False, False, {"ends": ends}

    def close(self):
        self.inner.close()


def async_vector(env_id, processes, per_process, seconds):
    """Env-steps/s of AsyncVectorEnv with `processes` subprocesses of `per_process` envs."""
    if per_process == 1:
        vec = gym.make_vec(
            env_id,
            num_envs=processes,
            vectorization_mode="async",
            vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
        )
        single_action = vec.single_action_space
        shape = (processes,)
    else:
        vec = gym.vector.AsyncVectorEnv(
            [lambda: BatchOfEnvs(env_id, per_process) for _ in range(processes)],
            autoreset_mode=AutoresetMode.SAME_STEP,
        )
        single_action = gym.make(env_id).action_space
        shape = (processes, per_process)
    rng = np.random.default_rng(0)
    vec.reset(seed=0)
    n = processes * per_process

    def batch():
        return actions(single_action, n, rng).reshape(shape + single_action.shape)

    # Warm-up: every subprocess has stepped.
    for _ in range(20):
        vec.step(batch())
    pids = [process.pid for process in vec.processes]
    steps = 0
    start, cpu = time.perf_counter(), time.process_time() + cpu_of(pids)
    deadline = start + seconds
    while time.perf_counter() < deadline:
        vec.step(batch())
        steps += n
    rate = steps / (time.perf_counter() - start)
    per_cpu = steps / (time.process_time() + cpu_of(pids) - cpu)
    vec.close()
    return rate, per_cpu


def preset_for(env_id, gprl_preset_dir):
    """A REINFORCE preset whose policy never moves: the trivial policy inside gprl."""
    path = os.path.join(gprl_preset_dir, f"{env_id}.toml")
    with open(path, "w") as f:
        f.write(
            f"""[run]
env = "gymnasium"
algorithm = "reinforce"
seed = 0
checkpoint_every = 0
episodes = 1
[env]
id = "{env_id}"
[algorithm]
episodes_per_step = 4
discount = 0.99
baseline = "none"
[algorithm.policy]
features = "state-bias"
sigma = {SIGMA}
sigma_final = {SIGMA}
sigma_decay_steps = 0
learn_sigma = false
learning_rate = 1e-12
adam = false
[evaluation]
episodes = 1
every = 0
"""
        )
    return path


def steady_rate(metrics):
    """Env-steps/s between the first and the last metrics row."""
    with open(metrics) as f:
        header = f.readline().strip().split(",")
        rows = [line.strip().split(",") for line in f if line.strip()]
    steps_col, wall_col = header.index("env_steps"), header.index("wall_s")
    first, last = rows[0], rows[-1]
    wall = float(last[wall_col]) - float(first[wall_col])
    if wall <= 0:
        raise RuntimeError(f"{metrics}: too short to measure a rate")
    return (float(last[steps_col]) - float(first[steps_col])) / wall


def gprl_run(gprl, preset, scratch, workers, per_worker, inprocess, episodes):
    """Env-steps/s of one gprl run (services, or --inprocess)."""
    # REINFORCE is on-policy: a worker starts its share of a batch, then waits for the
    # update (docs/design.md §3.2); a batch of 8 x W x K episodes, 8 per environment,
    # keeps that wait a small part of the time.
    per_step = max(8 * workers * per_worker, 32)
    episodes = max(episodes, 6 * per_step)
    episodes += -episodes % per_step
    out = os.path.join(scratch, f"w{workers}-k{per_worker}-{'in' if inprocess else 'svc'}")
    shutil.rmtree(out, ignore_errors=True)
    cmd = [
        gprl, "run", preset, "--out", out,
        "--workers", str(workers), "--envs-per-worker", str(per_worker),
        "--episodes-per-step", str(per_step), "--episodes", str(episodes),
    ]
    if inprocess:
        cmd.append("--inprocess")
    metrics = os.path.join(out, "metrics.csv")
    run = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # (learner's env_steps, CPU of the launcher and all its services) while the run is
    # in its steady state: from the first metrics row on, until the run stops.
    samples = []
    while run.poll() is None:
        time.sleep(0.2)
        try:
            with open(metrics) as f:
                rows = f.read().strip().split("\n")[1:]
        except FileNotFoundError:
            continue
        if rows and run.poll() is None:
            samples.append((float(rows[-1].split(",")[2]), cpu_of(tree(run.pid))))
    stderr = run.stderr.read()
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {stderr.strip()}")
    rate = steady_rate(metrics)
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    # Env-steps the simulators delivered: the learner's rate scaled by received / used
    # episodes (the policy never moves, so an episode past the target is as long as a
    # used one).
    delivered = summary.get("episodes_received", summary["episodes"]) / summary["episodes"]
    if inprocess:
        delivered = 1.0
    # The last samples can fall into the final evaluation and shutdown: stop at the last
    # sample whose step count still grew.
    if len(samples) < 2:
        raise RuntimeError(f"{' '.join(cmd)}: too short to sample its CPU")
    last = next(i for i, x in enumerate(samples) if x[0] == samples[-1][0])
    (s0, c0), (s1, c1) = samples[0], samples[max(last, 1)]
    per_cpu = (s1 - s0) * delivered / (c1 - c0) if c1 > c0 else float("nan")
    shutil.rmtree(out, ignore_errors=True)
    return rate * delivered, per_cpu


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gprl", default="target/release/gprl")
    parser.add_argument("--envs", default="InvertedDoublePendulum-v5,Pendulum-v1")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--per-worker", default="1,8,64")
    parser.add_argument("--seconds", type=float, default=3.0,
                        help="length of each measurement (gprl's: about that many env steps at the bare rate x W)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", help="also write every measurement here, one JSON object a line")
    args = parser.parse_args()
    workers = [int(w) for w in args.workers.split(",")]
    per_worker = [int(k) for k in args.per_worker.split(",")]
    scratch = tempfile.mkdtemp(prefix="gym-speed-")
    log = open(args.json, "a") if args.json else None

    def record(**row):
        if log:
            log.write(json.dumps(row) + "\n")
            log.flush()

    print(f"# gym_speed: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start")
    try:
        for repeat in range(args.repeats):
            for env_id in args.envs.split(","):
                preset = preset_for(env_id, scratch)
                bare, bare_cpu, episode_len = bare_loop(env_id, args.seconds)
                record(repeat=repeat, env=env_id, variant="bare", rate=bare, per_cpu=bare_cpu,
                       episode_len=episode_len)
                print(f"\n## {env_id} (repeat {repeat + 1}, load {os.getloadavg()[0]:.1f}): "
                      f"bare loop {bare:.0f} steps/s, {bare_cpu:.0f} per CPU-s = "
                      f"{1e6 / bare_cpu:.1f} µs CPU/step; episodes of {episode_len:.1f} steps\n")
                print("Each cell: env-steps per wall-second / per CPU-second (all processes).\n")
                print("| W | K | gprl in process | gprl services | async W*K | async W x K "
                      "| services / async W*K | services / async W x K |")
                print("|---|---|---|---|---|---|---|---|")
                inproc, services = {}, {}
                for w in workers:
                    episodes = int(bare * args.seconds * w / episode_len)
                    inproc[w] = gprl_run(args.gprl, preset, scratch, w, 1, True, episodes)
                    record(repeat=repeat, env=env_id, variant="inprocess", W=w,
                           rate=inproc[w][0], per_cpu=inproc[w][1])
                    for k in per_worker:
                        services[w, k] = gprl_run(args.gprl, preset, scratch, w, k, False, episodes)
                        flat = async_vector(env_id, w * k, 1, args.seconds)
                        grouped = async_vector(env_id, w, k, args.seconds) if k > 1 else flat
                        for variant, (rate, per_cpu) in [("services", services[w, k]),
                                                         ("async_flat", flat), ("async_grouped", grouped)]:
                            record(repeat=repeat, env=env_id, variant=variant, W=w, K=k,
                                   rate=rate, per_cpu=per_cpu)
                        cell = lambda x: f"{x[0]:.0f} / {x[1]:.0f}"
                        ratio = lambda a, b: f"{a[0] / b[0]:.2f} / {a[1] / b[1]:.2f}"
                        print(f"| {w} | {k} | {cell(inproc[w])} | {cell(services[w, k])} | {cell(flat)} "
                              f"| {cell(grouped)} | {ratio(services[w, k], flat)} "
                              f"| {ratio(services[w, k], grouped)} |", flush=True)
                one, last = workers[0], workers[-1]
                if last != one:
                    scaling = ", ".join(
                        f"K = {k}: {services[last, k][0] / services[one, k][0]:.2f}x wall, "
                        f"CPU per step {services[one, k][1] / services[last, k][1]:.2f}x"
                        for k in per_worker)
                    print(f"\ngprl services, W = {last} over W = {one}: {scaling}")
                print(f"gprl in process (W = {one}) adds {1e6 / inproc[one][1] - 1e6 / bare_cpu:.1f} µs CPU "
                      f"per step over the bare loop's {1e6 / bare_cpu:.1f} µs (wall: "
                      f"{1e6 / inproc[one][0] - 1e6 / bare:.1f} µs; load {os.getloadavg()[0]:.1f})")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
