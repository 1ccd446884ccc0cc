#!/usr/bin/env bash
# Run every fuzz target under AFL++ for SECONDS each (default 60), from the committed
# corpora, and print executions and coverage (edges found) per target. Crashes land in
# fuzz/afl/out/<target>/default/crashes/: copy them into fuzz/crashes/<target>/, where
# `cargo test -p gprl-fuzz` keeps them as regression tests.
#   fuzz/afl/run.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")"
seconds=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(episode snapshot checkpoint)
[ -n "${GPRL_FUZZ_NO_BUILD:-}" ] || cargo afl build --release --bins
export AFL_SKIP_CPUFREQ=1 AFL_NO_UI=1 AFL_I_DONT_CARE_ABOUT_MISSING_CRASHES=1 AFL_NO_AFFINITY=1
status=0
for target in "${targets[@]}"; do
    rm -rf "out/$target" && mkdir -p out
    cargo afl fuzz -V "$seconds" -i "../corpus/$target" -o "out/$target" \
        "target/release/$target" > "out-$target.log" 2>&1 || true
    stats="out/$target/default/fuzzer_stats"
    [ -f "$stats" ] || { echo "$target: AFL did not start"; tail -20 "out-$target.log"; exit 1; }
    field() { awk -F' *: *' -v k="$1" '$1 == k {print $2}' "$stats"; }
    crashes=$(field saved_crashes)
    echo "$target: ${seconds}s, $(field execs_done) executions ($(field execs_per_sec)/s), edges $(field edges_found) of $(field total_edges) ($(field bitmap_cvg)), corpus $(field corpus_count), crashes $crashes, hangs $(field saved_hangs)"
    [ "$crashes" = 0 ] || status=1
done
exit $status
