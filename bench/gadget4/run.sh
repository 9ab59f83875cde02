#!/usr/bin/env bash
# The real run behind docs/interpolation.md's accuracy figures (issue 22): GADGET-4, built from its
# public source, run on the shared Gadget-2 ICs with 81 outputs evenly in ln a from z = 10 to 0.
#
#   bench/gadget4/run.sh GADGET4_SOURCE [OUT]      (OUT default: /work/sim/gadget4)
#
# GADGET4_SOURCE: a GADGET-4 source tree (GPL-3, not part of this repository; run.sh writes its
# Makefile.systype, SYSTYPE Generic-gcc, and builds out of tree). Needs mpicxx, GSL,
# FFTW3 and serial HDF5 (Debian: libopenmpi-dev openmpi-bin libgsl-dev libfftw3-dev libhdf5-dev).
# Writes OUT/build (the executable), OUT/run/{param.txt,outputs.txt,log.txt} and the snapshots
# OUT/run/output/snapshot_000.hdf5 .. snapshot_080.hdf5, the folder that tests/test_interpolate.py
# and bench/interpolate_bench.py read (GAEPSI_SIM_RUN names another). Keep OUT out of the
# repository. One MPI rank (the machine is shared): 4.7 CPU minutes for 2 x 32^3 particles here.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
src="$(cd "${1:?usage: bench/gadget4/run.sh GADGET4_SOURCE [OUT]}" && pwd)"
out="${2:-/work/sim/gadget4}"
ics="${GAEPSI_SHARED_DATA:-$root/../shared/data}/lcdm_gas_littleendian.dat"
[ -f "$src/src/main/main.cc" ] || { echo "run.sh: $src: not a GADGET-4 source tree (no src/main/main.cc)" >&2; exit 2; }
[ -f "$ics" ] || { echo "run.sh: $ics: the shared Gadget-2 ICs are absent" >&2; exit 2; }
ics="$(cd "$(dirname "$ics")" && pwd)/$(basename "$ics")"
out="$(realpath -m "$out")"
case "$out/" in
  "$root"/*) echo "run.sh: $out is inside the repository; keep simulation outputs out of it" >&2; exit 2;;
esac
mkdir -p "$out/build" "$out/run"

# Build out of tree (GADGET-4's DIR=): Config.sh from here, SYSTYPE Generic-gcc, Debian's serial HDF5.
cp "$here/Config.sh" "$out/build/Config.sh"
echo 'SYSTYPE="Generic-gcc"' > "$src/Makefile.systype"
hdf5_incl="$(pkg-config --cflags hdf5 2>/dev/null || echo -I/usr/include/hdf5/serial)"
hdf5_libs="$(pkg-config --libs hdf5 2>/dev/null || echo "-L/usr/lib/x86_64-linux-gnu/hdf5/serial -lhdf5")"
if [ ! -x "$out/build/Gadget4" ] || [ "$here/Config.sh" -nt "$out/build/Gadget4" ]; then
  make -C "$src" -j "${JOBS:-2}" DIR="$out/build" PYTHON=python3 HDF5_INCL="$hdf5_incl" HDF5_LIBS="$hdf5_libs -lz" \
    > "$out/build/make.log" 2>&1 \
    || { tail -20 "$out/build/make.log" >&2; echo "run.sh: build failed, see $out/build/make.log" >&2; exit 1; }
fi

# The output list: a_k = 11^(k/80 - 1), k = 0..80 (z = 10 .. 0), evenly in ln a.
cd "$out/run"
python3 -c 'print("\n".join(f"{11.0 ** (k / 80 - 1):.17g}" for k in range(81)))' > outputs.txt
sed -e "s|@ICS@|$ics|" -e "s|@OUTPUTS@|$out/run/outputs.txt|" "$here/param.txt" > param.txt
rm -rf output && mkdir output
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
: > log.txt
mpirun -np 1 "$out/build/Gadget4" param.txt > log.txt 2>&1 &
pid=$!
# GADGET-4 runs on to TimeMax (a > 1, see param.txt): stop it once the last wanted snapshot is closed.
while kill -0 "$pid" 2>/dev/null; do
  if [ "$(grep -c 'SNAPSHOT: done with writing snapshot' log.txt)" -ge 81 ]; then
    touch output/stop
    break
  fi
  sleep 2
done
wait "$pid" || { tail -20 log.txt >&2; echo "run.sh: GADGET-4 failed, see $out/run/log.txt" >&2; exit 1; }
rm -rf output/stop output/restartfiles
n=$(ls output/snapshot_*.hdf5 | wc -l)
echo "run.sh: $n snapshots in $out/run/output (log: $out/run/log.txt)"
[ "$n" -ge 81 ]
