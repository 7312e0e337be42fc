#!/usr/bin/env bash
# Run one Monte Carlo study as P processes on this machine (or, with HOST set to a
# machine every process can reach, as the template for several machines):
#
#   scripts/montecarlo_processes.sh P CONFIG --n N --out DIR [other montecarlo options]
#
# Each process computes the chunks c with c % P == its id into DIR; process 0 merges
# them and writes the table, the worst runs and the report. Rerun the same command
# after an interruption: only the missing chunks are computed.
set -euo pipefail
P="$1"; shift
HOST="${HOST:-127.0.0.1}"
PORT="${PORT:-$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}"
pids=()
for ((i = 0; i < P; i++)); do
  FORMATION_JAX_COORDINATOR="$HOST:$PORT" FORMATION_JAX_NUM_PROCESSES="$P" FORMATION_JAX_PROCESS_ID="$i" \
    formation-jax montecarlo "$@" $([ "$i" -gt 0 ] && echo --quiet) &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=$?; done
exit "$rc"
