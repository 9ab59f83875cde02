#!/usr/bin/env bash
# A multi-node Slurm cluster on this one host, for tests/test_cluster*.py and for trying the
# workflow, huge mode and failures across nodes by hand:
#
#   tests/cluster/start.sh STATE_DIR [N]     (N >= 2 compute nodes, default 2; needs root)
#   . STATE_DIR/env                          (SLURM_CONF, GAEPSI_CLUSTER_*)
#   sinfo; srun -N 2 hostname; snakemake --profile profiles/slurm ...
#   tests/cluster/node.sh STATE_DIR kill|boot|exec K ...   (power a node off / on, run on it)
#   tests/cluster/stop.sh STATE_DIR
#
# The head node is this host's own namespaces: a bridge gaepsi-br at $NET.1 (10.231.0.1), and on
# it munged, MariaDB (127.0.0.1 only), slurmdbd (accounting: sacct), slurmctld. Compute node k
# is node<k>: its own network namespace (address 10.231.0.<10+k> on a veth pair to the bridge),
# hostname, PID namespace (its init is tests/cluster/node-init.sh; killing it is a power cut),
# IPC namespace, /tmp and /dev/shm, and its own munged with the cluster's key, then slurmd. The
# shared filesystem is everything else, the checkout and STATE_DIR included. Nothing of the
# host's Slurm setup is used or touched: /etc/slurm is STATE_DIR/etc only inside the nodes, the
# ports are 16827-16830 (the single-node cluster of tests/slurm: 16817-16818), ClusterName
# gaepsi-cluster. One such cluster per host (the bridge's alias names its STATE_DIR).
#
# Each node offers GAEPSI_CLUSTER_CPUS (default 4) CPUs and RealMemory = 90 % of this host's
# memory / N: Slurm's counts, not cores (the nodes share this host's cores; SlurmdParameters=
# config_overrides). Timings for tests: SlurmdTimeout 10 s (a node that stops answering is DOWN
# within ~15 s), KillWait 5 s (SIGTERM, then SIGKILL 5 s later, at a time limit or scancel).
#
# Exit status: 0 once all N nodes are idle (or this cluster was already up); 3 if this machine
# cannot host it (not root, a program missing, no network namespaces, names taken), saying why;
# 1 if a daemon did not come up (with its log's tail).
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: $0 STATE_DIR [N]" >&2; exit 2; }
STATE=$(realpath -m "$1")
N=${2:-2}
HERE=$(cd "$(dirname "$0")" && pwd)
source "$HERE/lib.sh"
CPUS=${GAEPSI_CLUSTER_CPUS:-4}
cannot() { echo "start.sh: $*" >&2; exit 3; }

[[ "$N" =~ ^[0-9]+$ ]] && [ "$N" -ge 2 ] && [ "$N" -le 200 ] || { echo "start.sh: N must be 2..200 (got $N)" >&2; exit 2; }
[ "$(id -u)" = 0 ] || cannot "must run as root (network namespaces, slurmd)"
for bin in munged munge slurmctld slurmd slurmdbd sacctmgr sinfo ip unshare nsenter mariadbd mariadb-install-db mariadb python3; do
  command -v "$bin" >/dev/null || cannot "$bin not found (tests/setup.sh installs slurm-wlm, slurmdbd, munge, mariadb-server, iproute2 as root)"
done
sock="$STATE/munge/munge.socket"
[ ${#sock} -lt 100 ] || cannot "STATE_DIR is too long for munge's socket path ($sock)"

env_ok() {  # this cluster answers: N nodes idle
  [ -f "$STATE/env" ] || return 1
  [ "$(SLURM_CONF=$STATE/etc/slurm.conf timeout 5 sinfo -h -N -t idle -o %N 2>/dev/null | sort -u | wc -l)" = "$N" ]
}
if ip link show "$BR" >/dev/null 2>&1; then
  owner=$(ip -o link show "$BR" | sed -n 's/.* alias //p')
  [ "$owner" = "$STATE" ] || cannot "bridge $BR exists and belongs to ${owner:-something else}: stop that cluster first (tests/cluster/stop.sh ${owner:-STATE})"
  if env_ok; then echo "start.sh: cluster in $STATE already up ($N nodes)"; exit 0; fi
elif ip -4 -o addr show | grep -q " $NET\."; then
  cannot "addresses $NET.* are in use here; set GAEPSI_CLUSTER_NET to a free /24 (e.g. 10.232.0)"
fi
if ! ip netns add gaepsi-probe 2>/dev/null; then cannot "cannot create network namespaces here"; fi
ip netns del gaepsi-probe

mkdir -p "$STATE"/{etc,log,run,munge,spool/ctld,mysql,work}
chmod 700 "$STATE/munge"
HOST=$(hostname -s)
MEM=$(free -m | awk -v n="$N" '/^Mem:/ {print int($2 * 0.9 / n)}')
export SLURM_CONF="$STATE/etc/slurm.conf"

# --- configuration -----------------------------------------------------------------------------
NODES="node[1-$N]"
{
  echo "$MARK"
  cat <<CONF
ClusterName=$CLUSTER
SlurmctldHost=$HOST($HEAD_ADDR)
SlurmctldPort=$PORT
SlurmdPort=$((PORT + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$STATE/munge/munge.socket
StateSaveLocation=$STATE/spool/ctld
SlurmdSpoolDir=$STATE/spool/%n
SlurmctldPidFile=$STATE/run/slurmctld.pid
SlurmdPidFile=$STATE/run/slurmd-%n.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd-%n.log
SlurmctldDebug=info
SlurmdDebug=info
SlurmdParameters=config_overrides
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=pmi2
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory,CR_LLN
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=2,bf_interval=5
# Accounting: slurmdbd + MariaDB; sacct reports each step's MaxRSS, TotalCPU, Elapsed
# (jobacct_gather/linux polls the steps' processes every second).
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=$HEAD_ADDR
AccountingStoragePort=$((PORT + 2))
# for slurmdbd connections this names munged's socket (AuthInfo is not used for them)
AccountingStoragePass=$STATE/munge/munge.socket
JobAcctGatherType=jobacct_gather/linux
JobAcctGatherFrequency=task=1
JobCompType=jobcomp/none
MinJobAge=600
ReturnToService=2
SlurmdTimeout=10
SlurmctldTimeout=30
MessageTimeout=10
InactiveLimit=0
KillWait=5
OverTimeLimit=0
CONF
  for k in $(seq 1 "$N"); do
    echo "NodeName=$(node_name "$k") NodeAddr=$(node_addr "$k") NodeHostname=$(node_name "$k") CPUs=$CPUS RealMemory=$MEM State=UNKNOWN"
  done
  echo "PartitionName=main Nodes=$NODES Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO"
} > "$STATE/etc/slurm.conf"
printf '%s\nCgroupPlugin=autodetect\nIgnoreSystemd=yes\n' "$MARK" > "$STATE/etc/cgroup.conf"

[ -s "$STATE/run/db.pass" ] || { head -c 18 /dev/urandom | base64 | tr -d '/+=' > "$STATE/run/db.pass"; chmod 600 "$STATE/run/db.pass"; }
DBPASS=$(cat "$STATE/run/db.pass")
cat > "$STATE/etc/slurmdbd.conf" <<CONF
$MARK
AuthType=auth/munge
AuthInfo=socket=$STATE/munge/munge.socket
DbdHost=$HOST
DbdPort=$((PORT + 2))
SlurmUser=root
LogFile=$STATE/log/slurmdbd.log
PidFile=$STATE/run/slurmdbd.pid
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$((PORT + 3))
StorageUser=slurm
StoragePass=$DBPASS
StorageLoc=slurm_acct_db
CONF
chmod 600 "$STATE/etc/slurmdbd.conf"

{
  echo "127.0.0.1 localhost"
  echo "$HEAD_ADDR $HOST"
  for k in $(seq 1 "$N"); do echo "$(node_addr "$k") $(node_name "$k")"; done
} > "$STATE/hosts"

{
  echo "ROOT=$ROOT"
  echo "N=$N"
} > "$STATE/cluster.vars"

fail() { echo "start.sh: $1" >&2; shift; tail -n 25 "$@" >&2 2>/dev/null; exit 1; }
wait_for() {  # seconds, command...
  local t=$1; shift
  for _ in $(seq 1 $((t * 5))); do "$@" >/dev/null 2>&1 && return 0; sleep 0.2; done
  return 1
}

# --- the head node's address on the nodes' bridge ------------------------------------------------
if ! ip link show "$BR" >/dev/null 2>&1; then
  ip link add "$BR" type bridge
  ip link set "$BR" alias "$STATE"
fi
ip addr replace "$HEAD_ADDR/24" dev "$BR"
ip link set "$BR" up

# --- munge: one key; the head's munged here, each node's own in its namespace --------------------
if [ ! -s "$STATE/munge/munge.key" ]; then
  dd if=/dev/urandom of="$STATE/munge/munge.key" bs=1024 count=1 status=none
  chmod 400 "$STATE/munge/munge.key"
fi
for k in $(seq 1 "$N"); do
  d="$STATE/nodes/$(node_name "$k")/munge"
  mkdir -p "$d" "$STATE/spool/$(node_name "$k")"
  chmod 700 "$d"
  install -m 400 "$STATE/munge/munge.key" "$d/munge.key"
done
if ! munge -n -S "$sock" >/dev/null 2>&1; then
  munged --force --key-file="$STATE/munge/munge.key" --socket="$sock" \
    --pid-file="$STATE/run/munged.pid" --log-file="$STATE/log/munged-head.log" \
    --seed-file="$STATE/munge/munged.seed"
fi

# --- accounting: MariaDB (own data folder, port on 127.0.0.1), slurmdbd -----------------------
MYSOCK="$STATE/run/mysqld.sock"
if [ ! -d "$STATE/mysql/mysql" ]; then
  mariadb-install-db --no-defaults --datadir="$STATE/mysql" --user=root \
    --auth-root-authentication-method=socket --skip-test-db >"$STATE/log/mariadb-install.log" 2>&1 \
    || fail "mariadb-install-db failed" "$STATE/log/mariadb-install.log"
fi
if ! mariadb --no-defaults -S "$MYSOCK" -e 'select 1' >/dev/null 2>&1; then
  (setsid mariadbd --no-defaults --datadir="$STATE/mysql" --socket="$MYSOCK" --port=$((PORT + 3)) \
     --bind-address=127.0.0.1 --user=root --pid-file="$STATE/run/mariadb.pid" \
     --log-error="$STATE/log/mariadb.log" --skip-name-resolve --innodb-buffer-pool-size=64M \
     --innodb-log-file-size=32M --innodb-lock-wait-timeout=900 --max-connections=50 \
     </dev/null >/dev/null 2>&1 &)
  wait_for 60 mariadb --no-defaults -S "$MYSOCK" -e 'select 1' || fail "MariaDB did not start" "$STATE/log/mariadb.log"
fi
mariadb --no-defaults -S "$MYSOCK" -e "CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY '$DBPASS';
  GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1'; FLUSH PRIVILEGES;"
if ! timeout 5 sacctmgr -n list cluster >/dev/null 2>&1; then
  slurmdbd
  wait_for 90 timeout 5 sacctmgr -n list cluster || fail "slurmdbd did not answer" "$STATE/log/slurmdbd.log"
fi
if ! sacctmgr -n -P list cluster format=cluster | grep -qx "$CLUSTER"; then
  sacctmgr -i add cluster "$CLUSTER" >/dev/null
fi

# --- controller ---------------------------------------------------------------------------------
if ! timeout 5 scontrol ping 2>/dev/null | grep -q UP; then
  slurmctld -i   # -i: ignore the state an earlier run left
  wait_for 30 sh -c 'timeout 5 scontrol ping | grep -q UP' || fail "slurmctld did not answer" "$STATE/log/slurmctld.log"
fi

# --- compute nodes ------------------------------------------------------------------------------
mkdir -p /etc/slurm   # the mount point of the nodes' STATE/etc (nothing is written into it)
for k in $(seq 1 "$N"); do
  node_alive "$k" || node_boot "$k" || exit 1
done

cat > "$STATE/env" <<ENV
# The cluster of tests/cluster/start.sh $STATE $N: source this file.
export SLURM_CONF=$STATE/etc/slurm.conf
export GAEPSI_CLUSTER_STATE=$STATE
export GAEPSI_CLUSTER_NODES="$(for k in $(seq 1 "$N"); do printf '%s ' "$(node_name "$k")"; done | sed 's/ $//')"
ENV

for _ in $(seq 1 90); do
  if env_ok; then echo "start.sh: $N nodes idle (. $STATE/env)"; exit 0; fi
  for state in $(sinfo -h -N -o '%N:%T' 2>/dev/null); do
    case "${state#*:}" in down*|drain*|unknown*) scontrol update NodeName="${state%%:*}" State=RESUME 2>/dev/null || true ;; esac
  done
  sleep 1
done
echo "start.sh: nodes did not become idle:" >&2
sinfo -N -o '%N %T %E' >&2 || true
tail -n 15 "$STATE/log/slurmctld.log" "$STATE"/log/slurmd-*.log >&2
exit 1
