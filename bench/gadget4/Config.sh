# GADGET-4 compile-time options for the real run of bench/interpolate_bench.py (issue 22):
# the shared Gadget-2 ICs (../shared/data/lcdm_gas_littleendian.dat, 32³ gas + 32³ DM), SPH
# (always on in GADGET-4 when there is gas) with periodic self-gravity through TreePM.
# bench/gadget4/run.sh copies this file into the build; see docs/interpolation.md.

    PERIODIC
    SELFGRAVITY
    NTYPES=6
    NSOFTCLASSES=1
    PMGRID=128
    DOUBLEPRECISION=1
    GADGET2_HEADER
