#!/usr/bin/env sh
# Build the release binary and start a multi-process run: one learner, and per worker a
# simulator and a rollout worker, all children of `gprl run`.
#
#   launch/launch.sh PRESET [WORKERS] [more `gprl run` flags…]
#   launch/launch.sh pole-reinforce 4 --envs-per-worker 8 --seed 3
#
# Ctrl-C stops every service within 2 s and removes the run's shared memory.
set -eu
if [ $# -lt 1 ]; then
    echo "usage: $0 PRESET [WORKERS] [gprl run flags...]" >&2
    exit 2
fi
preset=$1
shift
workers=1
if [ $# -ge 1 ]; then
    case $1 in
        -*) ;;
        *) workers=$1; shift ;;
    esac
fi
cd "$(dirname "$0")/.."
cargo build --release --quiet
exec ./target/release/gprl run "$preset" --workers "$workers" "$@"
