#!/usr/bin/env bash
# Soak run (docs/soak.md): GP Q-learning on mountain car with 4 workers for about MINUTES
# minutes, one worker process killed with SIGKILL every minute, the memory of every process
# of the run and the run's shared memory sampled every 10 s; at the end, the run's
# invariants checked (the exit status says whether they held). Not a CI test.
# With --chaos (launch/experiments/soak-chaos.sh): any service, SIGKILL or SIGSTOP/SIGCONT.
#
# Usage: launch/experiments/soak.sh [MINUTES] [--minutes M] [--preset P] [--episodes N |
#          --steps N] [--workers W] [--kill-every S] [--chaos] [--sample-every S]
#          [--calibrate S] [--no-kill] [--out DIR]
#   MINUTES / --minutes  how long the soak should last (default 30; fractions allowed)
#   --preset P           the run's preset (default mc-gp-q)
#   --episodes N         the run's target; by default it is sized to last MINUTES at the
#                        episode rate a calibration run (same preset and workers, no kills,
#                        --calibrate S seconds, default 60) reaches in its second half
#   --steps N            the same, in updates (gradient steps) instead of episodes
#                        (`--steps auto`: calibrated, as without a target)
#   --kill-every S       seconds between kills (default 60), for as long as the run lasts;
#                        --no-kill: never kill
#   --chaos              instead: every 10-30 s (uniform) a random service (simulator,
#                        worker or learner) gets SIGKILL, or SIGSTOP and 1-5 s later SIGCONT
#   --sample-every S     seconds between samples (default 10)
#   --out DIR            default runs/soak-<UTC time>
# Environment: GPRL=path/to/gprl skips `cargo build --release`.
#
# Writes into DIR: run/ (the run's own output: summary.json, metrics.csv, …),
# samples.csv (t_s,kind,role,pid,bytes; kind = rss | shm_apparent | shm_allocated),
# kills.csv (t_s,role,pid,signal), launcher.log, calibration/, leftovers.txt, and
# report.txt (printed at the end).
set -euo pipefail
cd "$(dirname "$0")/../.."

minutes=30
preset=mc-gp-q
target_kind=episodes
target=""
workers=4
kill_every=60
chaos=0
sample_every=10
kill=1
calibrate_s=60
out="runs/soak-$(date -u +%Y%m%dT%H%M%S)"
while [ $# -gt 0 ]; do
  case "$1" in
    --minutes) minutes="$2"; shift 2 ;;
    --preset) preset="$2"; shift 2 ;;
    --episodes) target_kind=episodes; target="${2#auto}"; shift 2 ;;
    --steps) target_kind=steps; target="${2#auto}"; shift 2 ;;
    --workers) workers="$2"; shift 2 ;;
    --kill-every) kill_every="$2"; shift 2 ;;
    --chaos) chaos=1; shift ;;
    --sample-every) sample_every="$2"; shift 2 ;;
    --calibrate) calibrate_s="$2"; shift 2 ;;
    --no-kill) kill=0; shift ;;
    --out) out="$2"; shift 2 ;;
    [0-9]*) minutes="$1"; shift ;;
    *) echo "soak.sh: unknown argument $1 (see the head of $0)" >&2; exit 2 ;;
  esac
done
# Minutes may be fractional (a short check of the sampling: --minutes 0.5).
duration_s=$(awk -v m="$minutes" 'BEGIN { printf "%d", m * 60 }')

if [ -z "${GPRL:-}" ]; then
  cargo build --release --bin gprl
  GPRL=target/release/gprl
fi
mkdir -p "$out"
samples="$out/samples.csv"
kills="$out/kills.csv"
echo "t_s,kind,role,pid,bytes" > "$samples"
echo "t_s,role,pid,signal" > "$kills"

# Episodes (or updates) per second of the second half of a run of `calibrate_s` seconds:
# the soak's run must end by reaching its target, and the rate depends on the machine and
# its load. metrics.csv's first column counts updates, its second episodes.
calibrate() {
  local column=2
  [ "$target_kind" = steps ] && column=1
  nice -n 10 "$GPRL" run "$preset" --workers "$workers" "--$target_kind" 1000000000 \
    --out "$out/calibration" > "$out/calibration.log" 2>&1 &
  local pid=$!
  sleep "$calibrate_s"
  kill -INT "$pid" 2>/dev/null || true
  wait "$pid" || true
  awk -F, -v c="$column" 'NR > 1 { done[NR] = $c; wall[NR] = $4; last = NR }
    END {
      if (last < 3) { print 0; exit }
      for (i = 2; i <= last && wall[i] < wall[last] / 2; i++) {}
      printf "%.2f", (done[last] - done[i]) / (wall[last] - wall[i] + 1e-9)
    }' "$out/calibration/metrics.csv"
}
if [ -z "$target" ]; then
  rate=$(calibrate)
  target=$(awk -v r="$rate" -v d="$duration_s" 'BEGIN { n = int(r * d); print (n > 100 ? n : 100) }')
  echo "soak: calibration: $rate $target_kind/s -> a target of $target $target_kind for ${duration_s}s"
fi
# A run that has not reached its target by three times the planned duration is stopped.
give_up_s=$(( 3 * duration_s > 600 ? 3 * duration_s : 600 ))

nice -n 10 "$GPRL" run "$preset" --workers "$workers" "--$target_kind" "$target" \
  --out "$out/run" > "$out/launcher.log" 2>&1 &
launcher=$!
trap 'kill -INT $launcher 2>/dev/null || true' INT TERM
start=$(date +%s)

# The run id names the services' command lines (`--run-id ID`) and the run's files.
for _ in $(seq 100); do
  [ -s "$out/run/run_id" ] && break
  sleep 0.1
done
if [ ! -s "$out/run/run_id" ]; then
  echo "soak: the run did not start (no run id after 10 s):" >&2
  cat "$out/launcher.log" >&2
  exit 1
fi
run_id=$(tr -d '\n' < "$out/run/run_id")
if [ "$chaos" = 1 ]; then
  faults="chaos: a random service every 10-30 s"
else
  faults="killing a worker every ${kill_every}s"
fi
echo "soak: run $run_id ($preset), launcher pid $launcher, $workers workers," \
  "target $target $target_kind, $faults -> $out"

# "pid role" for every live process of the run: the launcher, and each service, named by
# its subcommand and worker number (`worker-2`, `sim-2`, `learner`).
processes() {
  echo "$launcher launcher"
  local dir pid args
  for dir in /proc/[0-9]*; do
    pid=${dir#/proc/}
    args=$(tr '\0' ' ' 2>/dev/null < "$dir/cmdline") || continue
    case " $args " in
      *" --run-id $run_id "*)
        grep -q '^State:.*Z' 2>/dev/null < "$dir/status" && continue
        awk -v pid="$pid" '{
          role = $2
          for (i = 3; i < NF; i++) if ($i == "--worker") role = role "-" $(i + 1)
          print pid, role
        }' <<< "$args" ;;
    esac
  done
}

sample() {
  local t=$(( $(date +%s) - start )) pid role rss
  while read -r pid role; do
    rss=$(awk '/^VmRSS:/ { print $2 * 1024 }' 2>/dev/null < "/proc/$pid/status") || continue
    [ -n "$rss" ] && echo "$t,rss,$role,$pid,$rss" >> "$samples"
  done < <(processes)
  # Apparent size (what the files promise) and allocated size (pages touched so far).
  find /dev/shm -maxdepth 1 -name "iox2_gprl${run_id}_*" -printf '%s %b\n' 2>/dev/null |
    awk -v t="$t" '{ a += $1; b += $2 * 512 }
      END { printf "%s,shm_apparent,all,,%d\n%s,shm_allocated,all,,%d\n", t, a, t, b }' \
      >> "$samples"
}

# SIGKILL (or, with --chaos, half the time SIGSTOP, then SIGCONT 1-5 s later) one live
# process of the run whose role matches `pattern`, picked at random.
strike() {
  local pattern=$1 t=$(( $(date +%s) - start )) victim pid role signal=KILL
  victim=$(processes | awk -v p="$pattern" '$2 ~ p' | shuf -n 1)
  [ -n "$victim" ] || return 0
  pid=${victim%% *} role=${victim#* }
  [ "$chaos" = 1 ] && [ $(( RANDOM % 2 )) = 1 ] && signal=STOP
  kill -"$signal" "$pid" 2>/dev/null || return 0
  echo "$t,$role,$pid,$signal" >> "$kills"
  if [ "$signal" = STOP ]; then
    local pause=$(( 1 + RANDOM % 5 ))
    sleep "$pause"
    kill -CONT "$pid" 2>/dev/null || true
    echo "soak: t=${t}s stopped $role (pid $pid) for ${pause}s"
  else
    echo "soak: t=${t}s killed $role (pid $pid)"
  fi
}

next_fault() {
  if [ "$chaos" = 1 ]; then
    echo $(( $1 + 10 + RANDOM % 21 ))
  else
    echo $(( $1 + kill_every ))
  fi
}

next_sample=0
next_kill=$(next_fault 0)
stopping=0
while kill -0 "$launcher" 2>/dev/null; do
  now=$(( $(date +%s) - start ))
  if [ "$now" -ge "$next_sample" ]; then
    sample
    next_sample=$(( next_sample + sample_every ))
  fi
  if [ "$kill" = 1 ] && [ "$now" -ge "$next_kill" ]; then
    if [ "$chaos" = 1 ]; then strike '^(learner|worker-|sim-)'; else strike '^worker-'; fi
    next_kill=$(next_fault "$now")
  fi
  # Long past the planned duration with the target not reached: stop the run (its
  # summary then says `stopped` and the checks fail; the samples still tell the story).
  if [ "$stopping" = 0 ] && [ "$now" -ge "$give_up_s" ]; then
    echo "soak: the run is still going after ${give_up_s}s: stopping it"
    kill -INT "$launcher" 2>/dev/null || true
    stopping=1
  fi
  sleep 1
done
status=0
wait "$launcher" || status=$?
sample
echo "soak: the launcher exited with status $status after $(( $(date +%s) - start ))s"
# Whatever of the run outlived its launcher: processes, and files in /dev/shm and
# /tmp/iceoryx2.
{
  processes | awk '$2 != "launcher" { print "process", $0 }'
  find /dev/shm /tmp/iceoryx2 -name "iox2_gprl${run_id}_*" 2>/dev/null | sed 's/^/file /'
} > "$out/leftovers.txt" || true

python3 - "$out" "$status" "$target_kind" "$target" <<'EOF' | tee "$out/report.txt"
import csv, json, math, sys, tomllib
from collections import defaultdict
out, status, target_kind, target = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
rows = list(csv.DictReader(open(f"{out}/samples.csv")))
kills = list(csv.DictReader(open(f"{out}/kills.csv")))
end = max(int(r["t_s"]) for r in rows)
half = end / 2
signals = defaultdict(int)
for k in kills:
    signals[k.get("signal") or "KILL"] += 1
struck = ", ".join(f"{n} {s}" for s, n in sorted(signals.items())) or "none"
print(f"soak of {end} s, launcher exit status {status}, signals sent: {struck}")
by_role = defaultdict(int)
for k in kills:
    by_role[(k["role"].split("-")[0], k.get("signal") or "KILL")] += 1
if by_role:
    print("  by role: " + ", ".join(f"{r} {s} {n}" for (r, s), n in sorted(by_role.items())))
print("RSS per role (MiB), first half vs second half: min-max")
rss = defaultdict(lambda: ([], []))
for r in rows:
    if r["kind"] == "rss":
        rss[r["role"]][int(r["t_s"]) > half].append(int(r["bytes"]) / 2**20)
def span(xs):
    return f"{min(xs):7.1f}-{max(xs):7.1f}" if xs else "      -       "
for role in sorted(rss):
    first, second = rss[role]
    growth = f"  max second/first {max(second) / max(first):.3f}" if first and second else ""
    print(f"  {role:10s} {span(first)}   {span(second)}{growth}")
for kind in ("shm_apparent", "shm_allocated"):
    series = [(int(r["t_s"]), int(r["bytes"])) for r in rows if r["kind"] == kind]
    # The last sample is taken after the launcher exited (its files are gone then).
    live = [s for s in series if s[1] > 0] or series
    mid = next(s for s in live if s[0] >= half)
    print(f"/dev/shm {kind[4:]:9s} first {live[0][1] / 2**20:8.2f} MiB (t={live[0][0]} s),"
          f" mid {mid[1] / 2**20:8.2f} MiB (t={mid[0]} s),"
          f" last {live[-1][1] / 2**20:8.2f} MiB (t={live[-1][0]} s),"
          f" max {max(b for _, b in live) / 2**20:8.2f} MiB;"
          f" after the run: {series[-1][1]} bytes")
failed = []
def check(name, ok, detail=""):
    print(f"check {'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}")
    if not ok:
        failed.append(name)
def finish():
    print(f"{len(failed)} check(s) failed: {', '.join(failed)}" if failed else "every check held")
    sys.exit(1 if failed else 0)
leftovers = [line.strip() for line in open(f"{out}/leftovers.txt") if line.strip()]
check("nothing left behind (processes, /dev/shm, /tmp/iceoryx2)", not leftovers,
      "; ".join(leftovers[:5]))
check("the launcher exited with status 0", status == 0, str(status))
try:
    summary = json.load(open(f"{out}/run/summary.json"))
except (OSError, ValueError):
    check("the run completed (summary.json written)", False, "see launcher.log")
    finish()
keys = ["episodes", "gradient_steps", "worker_restarts", "simulator_restarts",
        "learner_restarts", "episodes_published", "episodes_received",
        "discarded_episodes", "lost_episodes", "dropped_episodes", "duplicate_episodes",
        "eval_mean_steps", "wall_s"]
print("summary.json: " + ", ".join(f"{k} {summary[k]}" for k in keys if k in summary))
published, received = summary.get("episodes_published"), summary.get("episodes_received")
if published is not None and received is not None:
    print(f"published - received = {published - received}"
          f" (kills: {len(kills)}, worker_restarts: {summary.get('worker_restarts')})")
reached = summary["gradient_steps"] if target_kind == "steps" else summary["episodes"]
check(f"the run reached its target of {target} {target_kind}", reached >= target, str(reached))
metrics = list(csv.DictReader(open(f"{out}/run/metrics.csv")))
steps = [int(row["step"]) for row in metrics]
check("every update has exactly one metrics row",
      steps == list(range(1, summary["gradient_steps"] + 1)),
      f"{len(steps)} rows for {summary['gradient_steps']} updates")
# Each row names the oldest and newest policy version among its update's episodes (empty
# for a row restored from a checkpoint). An on-policy update learns from exactly the
# version before it; an off-policy one from any, and its lag is printed.
versions = [(int(r["step"]), int(r["oldest_policy_version"]), int(r["newest_policy_version"]))
            for r in metrics if r.get("oldest_policy_version")]
if summary["algorithm"] in ("reinforce", "gp-reinforce"):
    # With run.policy_lag = 1 an update may also learn from the version before that one
    # (episodes started ahead, corrected by their importance weights).
    lag = tomllib.load(open(f"{out}/run/config.toml", "rb"))["run"].get("policy_lag", 1)
    # (A batch may then be all lagged: its newest episode one version back too.)
    mixed = [v for v in versions if not (v[0] - 1 - lag <= v[1] <= v[2] <= v[0] - 1)]
    check(f"no update used episodes older than {lag} version(s) before the one before it",
          bool(versions) and not mixed,
          f"{len(versions)} rows with versions, {len(mixed)} otherwise"
          + (f", first: update {mixed[0][0]} used versions {mixed[0][1]}-{mixed[0][2]}"
             if mixed else ""))
elif versions:
    print(f"policy lag (update - 1 - oldest version of its episodes): max "
          f"{max(s - 1 - o for s, o, _ in versions)} over {len(versions)} updates")
lost, discarded = summary["lost_episodes"], summary["discarded_episodes"]
check("published = received + lost (discarded ones were never published)",
      published == received + lost,
      f"{published} = {received} + {lost}; discarded {discarded}, stale"
      f" {summary['stale_episodes']}, dropped {summary['dropped_episodes']}")
check("no episode arrived twice", summary["duplicate_episodes"] == 0,
      str(summary["duplicate_episodes"]))
if summary.get("status") == "stopped":
    # A stopped run's summary has the accounting so far, and no parameters.json.
    check("the run was not stopped", False, f"stopped by {summary['stopped']['signal']}")
else:
    parameters = json.load(open(f"{out}/run/parameters.json"))
    check("every learned parameter is finite", all(math.isfinite(p) for p in parameters),
          f"{len(parameters)} parameters")
for role in sorted(rss):
    first, second = rss[role]
    if first and second:
        check(f"RSS of {role} flat (second-half max <= 1.25 x first-half max)",
              max(second) <= 1.25 * max(first), f"{max(second) / max(first):.3f}")
apparent = [(int(r["t_s"]), int(r["bytes"])) for r in rows
            if r["kind"] == "shm_apparent" and int(r["bytes"]) > 0]
if apparent:
    mid = next(b for t, b in apparent if t >= half)
    check("/dev/shm flat (last apparent size <= 1.1 x the middle one)",
          apparent[-1][1] <= 1.1 * mid, f"{mid} -> {apparent[-1][1]} bytes")
finish()
EOF
