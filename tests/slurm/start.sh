#!/usr/bin/env bash
# Start a single-node Slurm cluster on localhost, for the workflow's Slurm test (and anyone who
# wants to try `snakemake --profile profiles/slurm` on one machine).
#
#   tests/slurm/start.sh [STATE_DIR]      (default /tmp/gaepsi-slurm; needs root)
#   export SLURM_CONF=STATE_DIR/slurm.conf
#   ... sbatch / squeue / snakemake --profile profiles/slurm ...
#   tests/slurm/stop.sh [STATE_DIR]
#
# Everything lives in STATE_DIR: slurm.conf and cgroup.conf (one node = this host with its CPUs
# (CPUS below) and RealMemory from `free`), a fresh munge key, munged's socket, the daemons'
# logs, pid files and spool. The two .conf files are also copied to /etc/slurm/, where srun
# inside a job finds them (snakemake's Slurm jobstep drops SLURM_CONF for its nested srun);
# an /etc/slurm/slurm.conf that this script did not write is never touched (exit 3). No accounting database: MinJobAge is raised so that
# `squeue` still knows a job for 10 minutes after it ended (the Slurm executor plugin's
# `--slurm-status-command squeue` relies on that). Idempotent: if this cluster already answers,
# it returns at once. Exit status 0 once `sinfo` shows the node idle; 1 with the logs otherwise.
set -euo pipefail
STATE=${1:-/tmp/gaepsi-slurm}
CPUS=${SLURM_TEST_CPUS:-$(nproc)}
PORT_CTLD=${SLURM_TEST_PORT:-16817}
PORT_D=$((PORT_CTLD + 1))
HOST=$(hostname -s)
export SLURM_CONF="$STATE/slurm.conf"

for bin in munged slurmctld slurmd sinfo; do
  command -v "$bin" >/dev/null || { echo "start.sh: $bin not found (install slurm-wlm and munge: tests/setup.sh)" >&2; exit 3; }
done
[ "$(id -u)" = 0 ] || { echo "start.sh: must run as root (slurmd runs jobs as their users)" >&2; exit 3; }

if [ -f "$SLURM_CONF" ] && timeout 5 sinfo -h -o %T 2>/dev/null | grep -qx idle; then
  echo "start.sh: cluster in $STATE already up"; exit 0
fi

mkdir -p "$STATE"/{spool/ctld,spool/d,log,run,munge}
chmod 700 "$STATE/munge"
# RealMemory: what the node really has, less a margin for the OS (MiB).
MEM=$(free -m | awk '/^Mem:/ {print int($2 * 0.9)}')

MARK="# written by gaepsi tests/slurm/start.sh"
for f in slurm.conf cgroup.conf; do
  if [ -e "/etc/slurm/$f" ] && ! head -n 1 "/etc/slurm/$f" | grep -qx "$MARK"; then
    echo "start.sh: /etc/slurm/$f exists and is not ours: a Slurm is configured here already" >&2; exit 3
  fi
done

cat > "$STATE/slurm.conf" <<CONF
$MARK
ClusterName=gaepsi-test
SlurmctldHost=$HOST
SlurmctldPort=$PORT_CTLD
SlurmdPort=$PORT_D
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$STATE/munge/munge.socket
StateSaveLocation=$STATE/spool/ctld
SlurmdSpoolDir=$STATE/spool/d
SlurmctldPidFile=$STATE/run/slurmctld.pid
SlurmdPidFile=$STATE/run/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
# CPUs (SLURM_TEST_CPUS) may be more than this host's cores: Slurm's counts, not cores
SlurmdParameters=config_overrides
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=pmi2
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
# No accounting database: keep finished jobs visible to squeue for 10 min.
MinJobAge=600
ReturnToService=2
SlurmdTimeout=60
InactiveLimit=0
KillWait=5
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
cat > "$STATE/cgroup.conf" <<CONF
$MARK
# proctrack/linuxproc and task/none: no cgroup use (works inside containers).
CgroupPlugin=autodetect
IgnoreSystemd=yes
CONF

mkdir -p /etc/slurm
cp "$STATE/slurm.conf" "$STATE/cgroup.conf" /etc/slurm/

# A fresh munge key for this cluster only.
if [ ! -s "$STATE/munge/munge.key" ]; then
  dd if=/dev/urandom of="$STATE/munge/munge.key" bs=1024 count=1 status=none
  chmod 400 "$STATE/munge/munge.key"
fi
if ! [ -S "$STATE/munge/munge.socket" ] || ! munge -n -S "$STATE/munge/munge.socket" >/dev/null 2>&1; then
  munged --force --key-file="$STATE/munge/munge.key" --socket="$STATE/munge/munge.socket" \
    --pid-file="$STATE/run/munged.pid" --log-file="$STATE/log/munged.log" \
    --seed-file="$STATE/munge/munged.seed"
fi

slurmctld -f "$SLURM_CONF" -i   # -i: ignore state left by an earlier run
slurmd -f "$SLURM_CONF"

for _ in $(seq 1 60); do
  state=$(timeout 5 sinfo -h -n "$HOST" -o %T 2>/dev/null || true)
  if [ "$state" = idle ]; then echo "start.sh: node $HOST idle (SLURM_CONF=$SLURM_CONF)"; exit 0; fi
  if [ "$state" = "down" ] || [ "$state" = "down*" ]; then scontrol update NodeName="$HOST" State=RESUME 2>/dev/null || true; fi
  sleep 1
done
echo "start.sh: node did not become idle; last state '${state:-none}'" >&2
tail -n 20 "$STATE"/log/*.log >&2
exit 1
