#!/usr/bin/env bash
# Soak run (docs/soak.md): GP Q-learning on mountain car with 4 workers for about MINUTES
# minutes, one worker process killed with SIGKILL every minute, the memory of every process
# of the run and the run's shared memory sampled every 10 s. Not a CI test.
#
# Usage: launch/experiments/soak.sh [MINUTES] [--minutes M] [--episodes N] [--workers W]
#          [--kill-every S] [--sample-every S] [--calibrate S] [--no-kill] [--out DIR]
#   MINUTES / --minutes  how long the soak should last (default 30; fractions allowed)
#   --episodes N         the run's target; by default it is sized to last MINUTES at the
#                        episode rate a calibration run (same preset and workers, no kills,
#                        --calibrate S seconds, default 60) reaches in its second half
#   --kill-every S       seconds between kills (default 60), for as long as the run lasts;
#                        --no-kill: never kill
#   --sample-every S     seconds between samples (default 10)
#   --out DIR            default runs/soak-<UTC time>
# Environment: GPRL=path/to/gprl skips `cargo build --release`.
#
# Writes into DIR: run/ (the run's own output: summary.json, metrics.csv, …),
# samples.csv (t_s,kind,role,pid,bytes; kind = rss | shm_apparent | shm_allocated),
# kills.csv (t_s,role,pid), launcher.log, calibration/, and report.txt (printed at the end).
set -euo pipefail
cd "$(dirname "$0")/../.."

minutes=30
episodes=""
workers=4
kill_every=60
sample_every=10
kill=1
calibrate_s=60
out="runs/soak-$(date -u +%Y%m%dT%H%M%S)"
while [ $# -gt 0 ]; do
  case "$1" in
    --minutes) minutes="$2"; shift 2 ;;
    --episodes) episodes="$2"; shift 2 ;;
    --workers) workers="$2"; shift 2 ;;
    --kill-every) kill_every="$2"; shift 2 ;;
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
echo "t_s,role,pid" > "$kills"

# Episodes per second of the second half of a run of `calibrate_s` seconds: the launcher
# writes no summary when it is interrupted, so the soak's run must end by reaching its
# target, and the rate depends on the machine and its load.
calibrate() {
  nice -n 10 "$GPRL" run mc-gp-q --workers "$workers" --episodes 1000000000 \
    --out "$out/calibration" > "$out/calibration.log" 2>&1 &
  local pid=$!
  sleep "$calibrate_s"
  kill -INT "$pid" 2>/dev/null || true
  wait "$pid" || true
  awk -F, 'NR > 1 { episodes[NR] = $2; wall[NR] = $4; last = NR }
    END {
      if (last < 3) { print 0; exit }
      for (i = 2; i <= last && wall[i] < wall[last] / 2; i++) {}
      printf "%.2f", (episodes[last] - episodes[i]) / (wall[last] - wall[i] + 1e-9)
    }' "$out/calibration/metrics.csv"
}
if [ -z "$episodes" ]; then
  rate=$(calibrate)
  episodes=$(awk -v r="$rate" -v d="$duration_s" 'BEGIN { n = int(r * d); print (n > 100 ? n : 100) }')
  echo "soak: calibration: $rate episodes/s -> a target of $episodes episodes for ${duration_s}s"
fi
# A run that has not reached its target by three times the planned duration is stopped.
give_up_s=$(( 3 * duration_s > 600 ? 3 * duration_s : 600 ))

nice -n 10 "$GPRL" run mc-gp-q --workers "$workers" --episodes "$episodes" \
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
echo "soak: run $run_id, launcher pid $launcher, $workers workers, target $episodes episodes," \
  "killing a worker every ${kill_every}s -> $out"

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

kill_a_worker() {
  local t=$(( $(date +%s) - start )) victim
  victim=$(processes | awk '$2 ~ /^worker-/' | shuf -n 1)
  [ -n "$victim" ] || return 0
  kill -KILL "${victim%% *}" 2>/dev/null || return 0
  echo "$t,${victim#* },${victim%% *}" >> "$kills"
  echo "soak: t=${t}s killed ${victim#* } (pid ${victim%% *})"
}

next_sample=0
next_kill=$kill_every
stopping=0
while kill -0 "$launcher" 2>/dev/null; do
  now=$(( $(date +%s) - start ))
  if [ "$now" -ge "$next_sample" ]; then
    sample
    next_sample=$(( next_sample + sample_every ))
  fi
  if [ "$kill" = 1 ] && [ "$now" -ge "$next_kill" ]; then
    kill_a_worker
    next_kill=$(( next_kill + kill_every ))
  fi
  # Long past the planned duration with the target not reached: stop the run (it then
  # writes no summary; the samples still tell the story).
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

python3 - "$out" "$status" <<'EOF' | tee "$out/report.txt"
import csv, json, sys
from collections import defaultdict
out, status = sys.argv[1], int(sys.argv[2])
rows = list(csv.DictReader(open(f"{out}/samples.csv")))
kills = list(csv.DictReader(open(f"{out}/kills.csv")))
end = max(int(r["t_s"]) for r in rows)
half = end / 2
print(f"soak of {end} s, launcher exit status {status}, {len(kills)} workers killed")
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
try:
    summary = json.load(open(f"{out}/run/summary.json"))
except (OSError, ValueError):
    print("no run/summary.json: the run did not finish (see launcher.log)")
    sys.exit(0)
keys = ["episodes", "gradient_steps", "worker_restarts", "simulator_restarts",
        "learner_restarts", "episodes_published", "episodes_received",
        "discarded_episodes", "lost_episodes", "dropped_episodes", "duplicate_episodes",
        "eval_mean_steps", "wall_s"]
print("summary.json: " + ", ".join(f"{k} {summary[k]}" for k in keys if k in summary))
published, received = summary.get("episodes_published"), summary.get("episodes_received")
if published is not None and received is not None:
    print(f"published - received = {published - received}"
          f" (kills: {len(kills)}, worker_restarts: {summary.get('worker_restarts')})")
EOF
