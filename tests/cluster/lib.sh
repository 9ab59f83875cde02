# Shared by tests/cluster/{start,stop,node}.sh (sourced, not run). Needs STATE (absolute).
#
# The cluster's names and numbers, one place:
#   bridge gaepsi-br (address $NET.1: the head node = this host's own network namespace, where
#   slurmctld, slurmdbd, MariaDB and the users' commands run); node k (1..N) is "node<k>", in
#   network namespace gaepsi-node<k>, address $NET.$((10 + k)) on its eth0, the peer of veth
#   gaepsi-v<k> on the bridge. Ports: slurmctld, slurmd (inside each node), slurmdbd, MariaDB
#   (127.0.0.1 only) = $PORT .. $PORT+3; the single-node cluster of tests/slurm uses 16817-16818.
HERE=${HERE:-$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)}
ROOT=${ROOT:-$(cd "$HERE/../.." && pwd)}
NET=${GAEPSI_CLUSTER_NET:-10.231.0}
PORT=${GAEPSI_CLUSTER_PORT:-16827}
BR=gaepsi-br
HEAD_ADDR=$NET.1
CLUSTER=gaepsi-cluster
MARK="# written by gaepsi tests/cluster/start.sh"

node_name() { echo "node$1"; }
node_ns() { echo "gaepsi-node$1"; }
node_veth() { echo "gaepsi-v$1"; }
node_addr() { echo "$NET.$((10 + $1))"; }
# The node's init process (PID 1 of its PID namespace), by its pid in this namespace.
node_pid() { cat "$STATE/run/node$1.pid" 2>/dev/null || true; }
node_alive() { local p; p=$(node_pid "$1"); [ -n "$p" ] && [ -e "/proc/$p/ns/pid" ] \
  && [ "$(readlink "/proc/$p/ns/uts")" != "$(readlink /proc/self/ns/uts)" ]; }

# The node's network: its namespace, a veth pair (eth0 inside, gaepsi-v<k> on the bridge),
# its address, a default route through the head node. Idempotent.
node_net() {
  local k=$1 ns veth addr
  ns=$(node_ns "$k"); veth=$(node_veth "$k"); addr=$(node_addr "$k")
  [ -e "/run/netns/$ns" ] || ip netns add "$ns"
  if ! ip link show "$veth" >/dev/null 2>&1; then
    ip link add "$veth" type veth peer name eth0 netns "$ns"
  fi
  ip link set "$veth" master "$BR" up
  ip -n "$ns" link set lo up
  ip -n "$ns" addr replace "$addr/24" dev eth0
  ip -n "$ns" link set eth0 up
  ip -n "$ns" route replace default via "$HEAD_ADDR"
}

# Boot node k: its PID, UTS, mount and IPC namespaces inside its network namespace, with
# node-init.sh as PID 1 (private /tmp, /dev/shm, /etc/slurm, /etc/hosts, munge folder; munged,
# slurmd). Returns once slurmd has written its pid file.
node_boot() {
  local k=$1 name
  name=$(node_name "$k")
  node_net "$k"
  rm -f "$STATE/run/$name.pid" "$STATE/run/slurmd-$name.pid"
  (setsid nsenter --net="/run/netns/$(node_ns "$k")" \
     unshare --pid --fork --uts --mount --ipc --propagation private \
     bash "$HERE/node-init.sh" "$STATE" "$name" >>"$STATE/log/$name-init.log" 2>&1 </dev/null &)
  for _ in $(seq 1 100); do
    [ -s "$STATE/run/slurmd-$name.pid" ] && return 0
    sleep 0.1
  done
  echo "node $name did not start slurmd:" >&2
  tail -n 20 "$STATE/log/$name-init.log" "$STATE/log/slurmd-$name.log" >&2 2>/dev/null
  return 1
}

# Power node k off: SIGKILL to its PID 1 ends every process in the node at once (slurmd,
# slurmstepd, munged, the jobs). Its network namespace and veth stay (a node that is off).
node_kill() {
  local k=$1 pid
  pid=$(node_pid "$k")
  if [ -n "$pid" ] && node_alive "$k"; then
    kill -9 "$pid" 2>/dev/null || true
    for _ in $(seq 1 50); do [ -e "/proc/$pid" ] || break; sleep 0.1; done
  fi
  rm -f "$STATE/run/node$k.pid"
}

# Run a command on node k (all its namespaces).
node_exec() {
  local k=$1; shift
  node_alive "$k" || { echo "node$k is not running" >&2; return 1; }
  nsenter -t "$(node_pid "$k")" -a --wd="$PWD" "$@"
}
