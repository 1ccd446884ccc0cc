#!/usr/bin/env bash
# Chaos soak (docs/soak.md, "Chaos with GP-REINFORCE"): an on-policy learner's run
# (pole-gp-reinforce, 3 workers) for 10 minutes while, every 10-30 s, a random service
# (simulator, worker or learner) gets SIGKILL, or SIGSTOP and SIGCONT 1-5 s later; then
# the soak's checks. Any option of soak.sh may follow (a later one wins).
exec "$(dirname "$0")/soak.sh" --preset pole-gp-reinforce --workers 3 --steps auto \
  --chaos --minutes 10 --calibrate 30 "$@"
