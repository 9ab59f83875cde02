"""What a workflow plan needs: disk and memory per frame and in total (docs/workflow.md,
"Disk and memory"), from the frame shape and the scene alone, so it is known before any job;
and how long each job runs (``seconds``, ``runtime_minutes``: the Slurm time limit a job asks
for, docs/scaling.md "Time limits").

One place for these numbers: the rules' ``mem_mb`` resources and the estimate the workflow
prints at planning (``snakemake -n``) both come from ``Budget``. Byte counts per frame pixel:

* maps (raster → colormap/limits): 4 B per channel (uncompressed float32 EXR, formats.maps.MapWriter);
* layers (colormap → composite): 8 B per sph layer (uint16 RGBA, formats.layers.LayerWriter);
* the frame PNG and its pyramid: ``FRAME_PNG_B`` and ``PYRAMID_B`` below (the frame's bytes per
  pixel measured by bench/scene_bench.py, bench/results/scene_bench.json, "bytes_per_px"; the
  pyramid is the frame's bytes times ``PYRAMID_OVER_FRAME``; both depend on the picture);
* a stage holds ~64 MB stripes (colormap, composite), ~1 GiB bands (raster) or ~2 tile rows
  (pyramid); percentile limits also keep 8 B per pixel for the value and 8 B for the mass.
"""
from __future__ import annotations

import functools
import json
import math
import os
from dataclasses import dataclass

MIB = 2**20
# A job's own: the stage command's interpreter, numpy, OpenImageIO and the C core, and on a
# cluster Snakemake's job step around it (sacct MaxRSS of the small sequence's jobs on
# tests/cluster: 155-250 MiB, so 300 is within 2x of each; bench/results/cluster.md,
# docs/scaling.md "Across Slurm nodes")
BASE_MB = 300
STRIPE_MB = 64                # colormap/composite stripe (formats.maps.RasterMaps, stages/composite.STRIPE_BYTES)
RASTER_BAND_MB = 1024         # stages/raster.BAND_BYTES
FRAME_PNG_B = 0.65            # per frame pixel: core/png.c's encoder (bench/results/scene_bench.json)
PYRAMID_OVER_FRAME = 1.5      # all levels' tiles (4/3 of the pixels, overlap, coarse levels denser)
PYRAMID_B = FRAME_PNG_B * PYRAMID_OVER_FRAME   # per frame pixel, all levels
PARTICLE_B = 48               # per particle in {snap}.particles (positions float64, h, m, a field)


@dataclass
class Budget:
    height: int
    width: int
    map_channels: int
    layers: int
    percentile_layers: int = 0      # sph layers whose own limits are percentiles
    particles: int | None = None    # particles a frame's scene reads (None: not known yet)
    tile_size: int = 254
    keep: tuple = ()                # config keep: intermediates not deleted (maps, layers)

    @property
    def pixels(self) -> int:
        return self.height * self.width

    @property
    def stripe_mb(self) -> float:
        """A colormap/composite stripe: STRIPE_MB, or the whole frame's float RGB and layer rows
        where the frame is smaller (stages/composite: rows = STRIPE_BYTES // row bytes)."""
        return min(STRIPE_MB, self.pixels * (16 + 8 * self.layers) / MIB)

    # -- disk (bytes) -----------------------------------------------------------------------
    def disk(self) -> dict:
        """Bytes per frame of each file between stages (particles: None where not known)."""
        px = self.pixels
        particles = None if self.particles is None else self.particles * PARTICLE_B
        # snapshots: an interpolated frame's temp snapshot (config frames), about the particles'
        # size (the same fields, as pipeline interpolate writes only what the scene needs)
        return {"particles": particles, "snapshots": particles,
                "maps": 4 * self.map_channels * px, "layers": 8 * self.layers * px,
                "frame": FRAME_PNG_B * px, "pyramid": PYRAMID_B * px}

    def kept_per_frame(self) -> float:
        """What stays on disk per frame at the end: frame, pyramid, and what ``keep`` names."""
        d = self.disk()
        return d["frame"] + d["pyramid"] + sum(d.get(k) or 0 for k in self.keep)

    def peak_per_frame(self) -> float:
        """The most a frame holds at once while its chain runs: colormap reads the maps while
        writing the layers (the particles live on until composite has drawn the points)."""
        d = self.disk()
        return (d["particles"] or 0) + d["maps"] + d["layers"]

    # -- memory (MiB) per job ---------------------------------------------------------------
    def mem_mb(self, stage: str, input_mb: float = 0.0) -> int:
        px, nch = self.pixels, self.map_channels
        if stage == "remap":
            return math.ceil(BASE_MB + 3 * input_mb)
        if stage == "interpolate":   # both snapshots as float64 (2x their float32) + the output
            return math.ceil(BASE_MB + 3 * input_mb)
        if stage == "raster":
            band = min(RASTER_BAND_MB * 1.5, 12 * nch * px / MIB)   # float64 maps + float32 copy
            return math.ceil(BASE_MB + 2 * input_mb + band)
        if stage in ("colormap", "limits"):
            return math.ceil(BASE_MB + 4 * self.stripe_mb + 16 * px * self.percentile_layers / MIB)
        if stage == "composite":
            return math.ceil(BASE_MB + 4 * self.stripe_mb + input_mb)
        if stage == "pyramid":
            return math.ceil(BASE_MB + self.width * 4 * 3 * 2 * (self.tile_size + 2) / MIB
                             + 4 * self.stripe_mb)
        raise KeyError(stage)

    def report(self, frames: int, in_flight: int | None = None) -> str:
        """Lines for the planning log: per frame and for all ``frames``; ``in_flight``: the most
        frames whose intermediates are on disk at once (``Plan.frames_in_flight``), giving the
        run's scratch peak (None: not told, as in huge mode, which has no intermediates)."""
        d = self.disk()

        def size(b):
            if b is None:
                return "?"
            for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
                if abs(b) < 1000 or unit == "PB":
                    return f"{b:.3g} {unit}"
                b /= 1000.0

        per = ", ".join(f"{k} {size(v)}" for k, v in d.items())
        mem = ", ".join(f"{s} {self.mem_mb(s)}" for s in
                        ("raster", "colormap", "composite", "pyramid"))
        peak = self.peak_per_frame()
        return "\n".join([
            f"plan: {frames} frame(s) of {self.width} x {self.height} px "
            f"({self.pixels / 1e6:.4g} Mpx), {self.map_channels} map channel(s), "
            f"{self.layers} sph layer(s)",
            f"plan: disk per frame: {per}",
            f"plan: intermediates (temp) peak {size(peak)} per frame in flight "
            f"({peak / self.pixels:.3g} B/px); kept per frame {size(self.kept_per_frame())}"
            f" ({self.kept_per_frame() / self.pixels:.2g} B/px; keep: {list(self.keep) or 'none'})",
            f"plan: total kept {size(frames * self.kept_per_frame())} for {frames} frame(s), "
            "plus the Time Machine's videos",
            *([f"plan: scratch peak {size(in_flight * peak)}: at most {in_flight} frame(s) in "
               f"flight (one per job slot; a frame's chain finishes before a new one starts)"]
              if in_flight else []),
            f"plan: memory per job (MiB, + particles where they are read): {mem}",
        ])


# --- time per job (the Slurm time limit: resources.runtime) -------------------------------------
# pipeline/data/runtime_rates.json, written by bench/runtime_bench.py (which also writes
# bench/results/runtime.md): per stage, the seconds of its command as start_s plus seconds per
# unit of the plan's sizes (Plan.stage_units: pixels, map or layer pixels, snapshot MB,
# particles, video pixels), fitted to Snakemake's benchmark files of local runs at three sizes
# on one thread; and job_start_s, what a Slurm job spends outside its commands (Snakemake in
# the job reading the workflow and its plan again).
RATES_PATH = os.path.join(os.path.dirname(__file__), "data", "runtime_rates.json")
# A job asks for RUNTIME_MARGIN times its estimate, rounded up to whole minutes (Slurm's
# time limits are minutes; Snakemake's runtime resource is minutes too), at least one, times
# the attempt (a job killed at its limit is retried with twice, then three times the time).
RUNTIME_MARGIN = 1.5


@functools.lru_cache(maxsize=None)
def rates(path: str = RATES_PATH) -> dict:
    """The runtime table (one line naming the file where it cannot be read)."""
    from .errors import InputError
    try:
        with open(path) as f:
            table = json.load(f)
        table["job_start_s"], table["stages"]   # noqa: B018 (the keys every estimate reads)
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f"cannot read the runtime table ({err}); bench/runtime_bench.py writes it",
                         where=path) from None
    return table


def seconds(stage: str, units: dict, table: dict | None = None) -> float:
    """Estimated seconds of ``stage``'s command for the plan's ``units`` of that job
    (``Plan.stage_units``): the table's start_s plus its seconds per unit times each unit."""
    from .errors import InputError
    table = table or rates()
    try:
        rate = table["stages"][stage]
    except KeyError:
        raise InputError(f"no runtime rates for stage {stage!r}; bench/runtime_bench.py writes them",
                         where=RATES_PATH) from None
    return rate["start_s"] + sum(rate["s_per"].get(k, 0.0) * v for k, v in units.items())


def runtime_minutes(command_seconds: float, attempt: int = 1, table: dict | None = None) -> int:
    """Minutes of time limit for a Slurm job whose commands take ``command_seconds`` by the
    estimate: RUNTIME_MARGIN times that plus the job's own start, in whole minutes (at least
    one), times ``attempt``."""
    table = table or rates()
    estimate = RUNTIME_MARGIN * (table["job_start_s"] + command_seconds)
    return max(1, math.ceil(estimate / 60)) * max(1, int(attempt))


# --- one frame in one process (pipeline render, pipeline.project) -----------------------------

def available_memory() -> int:
    """Bytes of memory available to a new allocation now (/proc/meminfo MemAvailable; else the
    free pages; 0 when unknown)."""
    import os
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 0


def frame_bytes(shape, scene, rgb: bool = True) -> int:
    """Bytes one in-memory frame holds (``pipeline.render.render``): per pixel 8 B for the mass
    map and for each mean map of every species an sph layer shows (float64, pipeline.raster),
    16 B for each layer with percentile limits (its values and masses), 12 B of float RGB and
    3 B of 8-bit image (``rgb``); particles come on top."""
    ny, nx = (int(v) for v in shape)
    maps = sum(1 + len(f) for f in scene.raster_quantities().values())
    percentile = sum(1 for layer in scene.sph_layers
                     if layer.limits.method == "percentile" and not layer.limits.reference)
    per_px = 8 * maps + 16 * percentile + (15 if rgb else 0)
    return ny * nx * per_px


def check_frame_memory(shape, scene, where: str = "--shape", rgb: bool = True) -> int:
    """Refuse (InputError, one line: the estimate against what is available) a frame that
    cannot fit in memory, before anything is read. Returns the estimate in bytes."""
    from .errors import InputError
    need = frame_bytes(shape, scene, rgb)
    have = available_memory()
    if have and need > have:
        ny, nx = shape
        raise InputError(f"a {nx}x{ny} frame needs about {need / 2**30:.3g} GiB of maps and image, "
                         f"more than the {have / 2**30:.3g} GiB available; give a smaller shape "
                         "(or pipeline huge for frames larger than one node)",
                         where=where, value=f"{ny}x{nx}")
    return need
