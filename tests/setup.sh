#!/usr/bin/env bash
# Installs the Debian packages the tests drive for real: Chromium (browser tests, through
# Playwright with executable_path=/usr/bin/chromium), Slurm and munge (the single-node cluster of
# tests/test_workflow_slurm.py), and for the multi-node cluster of tests/cluster (tests/test_cluster.py)
# also slurmdbd and MariaDB (accounting: sacct) and iproute2 (network namespaces, veth, bridge).
# Only as root with apt-get; elsewhere those tests skip and say why.
set -uo pipefail
need=()
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v slurmctld >/dev/null 2>&1 || need+=(slurm-wlm)
command -v munged  >/dev/null 2>&1 || need+=(munge)
command -v slurmdbd >/dev/null 2>&1 || need+=(slurmdbd)
command -v mariadbd >/dev/null 2>&1 || need+=(mariadb-server)
command -v ip >/dev/null 2>&1 || need+=(iproute2)
if [ ${#need[@]} -eq 0 ]; then echo "tests/setup.sh: system packages present"; exit 0; fi
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "tests/setup.sh: not root or no apt-get; tests needing ${need[*]} will skip"; exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null && apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null \
  && echo "tests/setup.sh: installed ${need[*]}" \
  || echo "tests/setup.sh: could not install ${need[*]}; those tests will skip"
exit 0
