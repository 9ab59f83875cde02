#!/usr/bin/env bash
# One compute node of the cluster of tests/cluster/start.sh:
#   node.sh STATE_DIR kill K        power node K off: its init gets SIGKILL, so slurmd,
#                                   slurmstepd, munged and every job process on it end at once
#   node.sh STATE_DIR boot K        power it on again (its own munged, slurmd; with
#                                   ReturnToService=2 Slurm takes it back once it registers)
#   node.sh STATE_DIR exec K CMD... run CMD on node K (its network, hostname, PIDs, /tmp)
#   node.sh STATE_DIR alive K       exit 0 if node K is running
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 STATE_DIR kill|boot|exec|alive K [CMD...]" >&2; exit 2; }
STATE=$(realpath -m "$1") what=$2 k=$3
shift 3
HERE=$(cd "$(dirname "$0")" && pwd)
source "$HERE/lib.sh"
case "$what" in
  kill) node_kill "$k" ;;
  boot) node_alive "$k" || node_boot "$k" ;;
  exec) node_exec "$k" "$@" ;;
  alive) node_alive "$k" ;;
  *) echo "node.sh: unknown action $what" >&2; exit 2 ;;
esac
