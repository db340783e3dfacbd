#!/usr/bin/env bash
# Stops what scripts/slurm-up.sh DIR started, by the pids in DIR's pid files (slurmd, then
# slurmctld, then munged), waiting up to 10 s for each. Safe to call twice.
set -uo pipefail

d=${1:?usage: scripts/slurm-down.sh DIR}
for pidfile in "$d/slurmd.pid" "$d/slurmctld.pid" "$d/munge/munged.pid"; do
    [ -f "$pidfile" ] || continue
    pid=$(cat "$pidfile")
    if kill "$pid" 2>/dev/null; then
        for _ in $(seq 1 50); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.2
        done
        kill -9 "$pid" 2>/dev/null || true
    fi
    rm -f "$pidfile"
done
# Array tasks that outlived slurmd (it does not kill them on a stop) would keep running.
pkill -f "slurmstepd: \[" 2>/dev/null || true
exit 0
