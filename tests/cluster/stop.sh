#!/usr/bin/env bash
# Tear down the cluster of tests/cluster/start.sh STATE_DIR: every node (its init killed, which
# ends all its processes; its namespace and veth deleted), slurmctld, slurmdbd, MariaDB, the
# head's munged, the bridge. STATE_DIR itself (logs, database) is kept. Idempotent.
set -uo pipefail
[ $# -ge 1 ] || { echo "usage: $0 STATE_DIR" >&2; exit 2; }
STATE=$(realpath -m "$1")
HERE=$(cd "$(dirname "$0")" && pwd)
source "$HERE/lib.sh"
N=$(sed -n 's/^N=//p' "$STATE/cluster.vars" 2>/dev/null)
[ -n "$N" ] || N=$(ls -d /run/netns/gaepsi-node* 2>/dev/null | wc -l)

stop_pidfile() {  # pidfile: SIGTERM, wait up to 20 s, then SIGKILL
  local pid
  [ -s "$1" ] || return 0
  pid=$(cat "$1")
  if kill "$pid" 2>/dev/null; then
    for _ in $(seq 1 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
    kill -9 "$pid" 2>/dev/null || true
  fi
  rm -f "$1"
}
for k in $(seq 1 "$N"); do
  node_kill "$k"
  ip link del "$(node_veth "$k")" 2>/dev/null
  ip netns del "$(node_ns "$k")" 2>/dev/null
  rm -f "$STATE/run/slurmd-$(node_name "$k").pid"
done
for name in slurmctld slurmdbd mariadb munged; do stop_pidfile "$STATE/run/$name.pid"; done
if ip link show "$BR" >/dev/null 2>&1; then
  owner=$(ip -o link show "$BR" | sed -n 's/.* alias //p')
  if [ "$owner" = "$STATE" ]; then ip link del "$BR"; else echo "stop.sh: $BR belongs to $owner: left alone" >&2; fi
fi
rm -f "$STATE/env"
echo "stop.sh: cluster in $STATE stopped"
