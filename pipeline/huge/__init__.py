"""``pipeline huge``: one still rendered by many MPI ranks, each owning a horizontal stripe.

    mpiexec -n 4 pipeline huge output/snap_007 --scene massiveblack --shape 60000x100000 \\
        --matrix "3,1,0;2,1,0;0,2,1" --limits limits.json --out still.dzi
    srun pipeline huge ...                         # the same under Slurm

What each rank does (stage names as in the timing report), and the module that does it:

1. ``read`` (``read``): the files of a multi-file snapshot are dealt out to the ranks (largest
   first, to the least loaded rank); a rank reads only the scene's fields of its files. Every
   particle keeps its global index (its place in the concatenated snapshot), from the files'
   headers.
2. ``remap`` (``read``): positions into the cuboid (``pipeline.remap.Remap``); bad particles are
   refused here, naming the file and index.
3. ``exchange`` (``decompose``): stripes are chosen (equal heights, or balanced by the number of
   particles whose kernels touch each block of rows, histogram allreduced) at multiples of
   ``T·2^K`` rows; each particle goes to every rank whose stripe (plus its halo) its kernel or
   drawn point touches (``MPI_Alltoallv``), then is sorted back into global order, so every pixel
   sums the same contributions in the same order as the single-process render.
4. ``limits`` (``limits``): normalisation is global: limits come from ``--limits`` (layers with a
   reference snapshot, as in ``pipeline render``), or are computed over the whole frame by
   ``limits.compute_limits`` — extremes by min/max reductions, percentiles from the positive
   pixels gathered on rank 0 (frames up to ``PERCENTILE_PIXELS``) — in a first raster pass whose
   maps are kept when they fit ``--cache-mb``.
5. ``raster`` / ``colour`` / ``points`` / ``tiles`` (``stripe``): the stripe is rendered in
   chunks of rows × columns (windows of columns aligned to the tiles, each with its halo
   columns, top to bottom; ``--chunk-mb`` each, as square as the alignment allows) by
   ``pipeline.frame`` (``raster_maps``, ``colour_rows``: what ``pipeline render`` does on the
   whole frame), and each chunk goes straight into the stripe's tiles (``StripePyramid``), so
   no rank ever holds its whole stripe and a chunk's height does not depend on the frame's
   width: a still far larger than memory renders.
6. ``coarse`` / ``publish`` (``coarse``): rank 0 makes the levels coarser than the local ones
   from every rank's level-K rows, then publishes the pyramid.

A rank that fails any stage makes every rank stop with that rank's error (``driver.Stages``):
the error names the rank, the stage and the file; nothing is published. The load imbalance
η = max/mean particles per stripe (the paper's Table 2) and each stage's seconds per rank are
printed by rank 0 and written to ``NAME.huge.json`` beside ``NAME.dzi`` (``report``).
"""
