#!/usr/bin/env bash
# Brings up a single-node Slurm cluster (Debian's slurm-wlm + munge) as plain background
# processes, everything (key, config, state, logs, pid files) in DIR; stop it with
# scripts/slurm-down.sh DIR. No systemd, loopback only (../shared/CLUSTER-NOTES.md).
#
#   scripts/slurm-up.sh DIR      # then: export SLURM_CONF=DIR/slurm.conf
#
# Installs slurm-wlm and munge with apt-get when they are missing (as root). Prints the
# SLURM_CONF path on success. Exit 3: Slurm is not installed and cannot be (no root or no
# apt-get); exit 1: it did not come up (the daemons' log tails are printed).
# SLURM_TEST_PORTS=P puts slurmctld on port P and slurmd on P+1 (default 16817).
set -euo pipefail

d=${1:?usage: scripts/slurm-up.sh DIR}
mkdir -p "$d"
d=$(cd "$d" && pwd)
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "slurm-up: installing slurm-wlm and munge" >&2
        apt-get update -qq >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
    else
        echo "slurm-up: slurm-wlm and munge are not installed and cannot be (needs root and apt-get)" >&2
        exit 3
    fi
fi

mkdir -p "$d/munge" "$d/state" "$d/spool" "$d/log"
chmod 0755 "$d/munge"
if [ ! -f "$d/munge/munge.key" ]; then
    head -c 1024 /dev/urandom >"$d/munge/munge.key"
    chmod 0400 "$d/munge/munge.key"
fi
munged --force --socket="$d/munge/munge.socket" --key-file="$d/munge/munge.key" \
    --pid-file="$d/munge/munged.pid" --log-file="$d/log/munged.log" \
    --seed-file="$d/munge/munge.seed"

ports=${SLURM_TEST_PORTS:-16817}
mem_mib=$(awk '/MemTotal/ {print int($2 / 2048)}' /proc/meminfo)
cpus=$(nproc)
cat >"$d/slurm.conf" <<CONF
ClusterName=hrltest
SlurmctldHost=localhost
SlurmUser=root
SlurmctldPort=$ports
SlurmdPort=$((ports + 1))
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$d/munge/munge.socket
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
MinJobAge=600
# Start a batch job as soon as a CPU frees up (the default lets the scheduler wait up to 3 s,
# which is most of a short run's time: see notes/SESSION-7.md).
SchedulerParameters=batch_sched_delay=0
ReturnToService=2
MpiDefault=none
MailProg=/bin/true
StateSaveLocation=$d/state
SlurmdSpoolDir=$d/spool
SlurmctldPidFile=$d/slurmctld.pid
SlurmdPidFile=$d/slurmd.pid
SlurmctldLogFile=$d/log/slurmctld.log
SlurmdLogFile=$d/log/slurmd.log
NodeName=localhost NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem_mib State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$d/slurm.conf"

slurmctld -i
slurmd -N localhost

for _ in $(seq 1 150); do
    state=$(sinfo -h -o %T 2>/dev/null || true)
    if [ "$state" = "idle" ]; then
        echo "$SLURM_CONF"
        exit 0
    fi
    sleep 0.2
done
echo "slurm-up: the node did not come up idle within 30 s (sinfo: '${state:-}')" >&2
tail -n 20 "$d/log/slurmctld.log" "$d/log/slurmd.log" >&2 || true
exit 1
