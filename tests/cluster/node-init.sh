#!/usr/bin/env bash
# PID 1 of one compute node of tests/cluster (started by lib.sh's node_boot inside the node's
# network namespace, under `unshare --pid --uts --mount --ipc`):
#   node-init.sh STATE NAME
# Gives the node what a real node has of its own: its hostname; a fresh /proc; an empty /tmp and
# /dev/shm (so nothing may rely on another node's scratch or shared memory: the checkout and
# STATE stay the shared filesystem, even when they lie under /tmp); /etc/slurm = STATE/etc
# (slurm.conf for srun inside jobs, which finds no SLURM_CONF there) and /etc/hosts =
# STATE/hosts; its own munged, with the cluster's key, at the socket path slurm.conf names. Then
# slurmd, and this process stays as the node's init, reaping orphans. Killing it (lib.sh's
# node_kill) ends every process of the node at once, as a power cut would.
set -euo pipefail
STATE=$1 NAME=$2
HERE=$(cd "$(dirname "$0")" && pwd)
source "$HERE/lib.sh"
# Our pid as the head node sees it: awk's parent, read from the head's /proc before it is remounted.
host_pid=$(awk '/^PPid:/ {print $2}' /proc/self/status)

mount -t proc proc /proc
# A sysfs of this network namespace (/sys/class/net: lo, eth0), with the host's cgroup tree
# bound back (slurmd's cgroup plugin looks for it, though proctrack/linuxproc uses none).
mount --rbind /sys/fs/cgroup /mnt
mount -t sysfs "sysfs-$NAME" /sys
mount --rbind /mnt /sys/fs/cgroup
umount -l /mnt
hostname "$NAME"
mount -t tmpfs -o mode=1777 "tmpfs-$NAME" /dev/shm
# A private /tmp; the shared folders that lie under /tmp are bound back into it.
mount --rbind /tmp /mnt
mount -t tmpfs -o mode=1777 "tmpfs-$NAME" /tmp
for shared in "$ROOT" "$STATE"; do
  case "$shared" in
    /tmp/*) mkdir -p "$shared"; mount --rbind "/mnt/${shared#/tmp/}" "$shared" ;;
  esac
done
umount -l /mnt
mount --bind "$STATE/etc" /etc/slurm
mount --bind "$STATE/hosts" /etc/hosts
mount --bind "$STATE/nodes/$NAME/munge" "$STATE/munge"

munged --force --key-file="$STATE/munge/munge.key" --socket="$STATE/munge/munge.socket" \
  --pid-file="$STATE/munge/munged.pid" --log-file="$STATE/log/munged-$NAME.log" \
  --seed-file="$STATE/munge/munged.seed"
echo "$host_pid" > "$STATE/run/$NAME.pid"
slurmd -f "$STATE/etc/slurm.conf"
echo "node-init: $NAME up (head pid $host_pid), $(ip -4 -o addr show dev eth0 | awk '{print $4}')"
exec python3 -c '
import os, time
while True:          # the node init: reap every orphan (slurmd and munged daemonize to us)
    try:
        os.wait()
    except ChildProcessError:
        time.sleep(1)
'
