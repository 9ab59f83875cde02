"""The workflow's plan, without Snakemake: which snapshots, the frame geometry, where every file
between stages goes, and each frame's metadata. ``workflow/rules/common.smk`` builds one ``Plan``
from the validated config (workflow/schemas/config.schema.yaml) and the rule files take their inputs,
outputs and parameters from it; tests/test_plan.py tests it directly.

    plan = Plan(config)                  # refuses bad input: pipeline.errors.InputError
    plan.names, plan.snapshots["snap_007"], plan.shape, plan.work("maps.exr", "snap_007")

Snapshots come from ``config["snapshots"]`` (a list of paths, or a glob; a multi-file snapshot
is named by its prefix, ``pipeline.snapshot.member_files``/``snapshot_of``) or are the synthetic
universe ``pipeline synth`` writes (``config["synthetic"]``). A frame is named by its snapshot's
file stem (``{snap}`` in the rules). The layout of the output folder is docs/stages.md's.
"""
from __future__ import annotations

import glob
import json
import math
import os
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError


def snapshot_name(path) -> str:
    """The {snap} name of a snapshot: its file stem (snap_007 for snap_007.hdf5, ic.dat -> ic;
    a multi-file snapshot is named by its prefix already)."""
    root, ext = os.path.splitext(os.path.basename(str(path)))
    return root if ext and not ext[1:].isdigit() else root + ext


def snapshot_files(path) -> list[str]:
    """The files that make up the snapshot at ``path`` (a file, or a multi-file prefix)."""
    from .snapshot import member_files
    return [str(p) for p in member_files(path)]


def configured_snapshots(spec, without_files: bool = False, must_exist: bool = True) -> list[str]:
    """``config["snapshots"]`` (a list, or a glob) -> ordered snapshot paths. Refuses a glob that
    matches nothing and a path that does not exist (unless planning ``without_files``, or
    ``must_exist`` is False: a job process, where a snapshot gone since the run's start fails its
    own frame's job, not the parse of every other job's Snakefile)."""
    from .snapshot import snapshot_of
    if isinstance(spec, str):
        if without_files:
            raise InputError("planning without files needs an explicit list of snapshot paths, "
                             "not a glob", where="config: snapshots", value=spec)
        files = [f for f in glob.glob(spec) if os.path.isfile(f)]
        if not files:
            raise InputError("the glob matches no file", where="config: snapshots", value=spec)
        paths = list(dict.fromkeys(snapshot_of(f) for f in sorted(files)))
    else:
        paths = [str(p) for p in spec]
    if not without_files and must_exist:
        for k, p in enumerate(paths):
            if not snapshot_files(p):
                raise InputError("no such snapshot file (nor multi-file parts .0, .1, ...)",
                                 where=f"config: snapshots[{k}]", value=p)
    return paths


def synthetic_snapshots(out: str, syn: dict) -> tuple[list, dict]:
    """The snapshots `pipeline synth` writes for ``config["synthetic"]`` (docs/stages.md):
    (paths, path -> its files)."""
    ext = ".hdf5" if syn["format"] == "hdf5" else ""
    paths, files = [], {}
    for i in range(syn["snapshots"]):
        path = f"{out}/snapshots/snap_{i:03d}{ext}"
        paths.append(path)
        files[path] = ([path] if syn["files"] == 1 else
                       [f"{out}/snapshots/snap_{i:03d}.{k}{ext}" for k in range(syn["files"])])
    return paths, files


def by_name(paths) -> dict:
    """name -> snapshot path, in time order; refuses two snapshots with one name."""
    out = {}
    for k, p in enumerate(paths):
        name = snapshot_name(p)
        if name in out:
            raise InputError(f"two snapshots are both named {name!r} ({out[name]} and {p}); "
                             "frames are named by file stem", where=f"config: snapshots[{k}]")
        out[name] = p
    return out


def common_box(snapshots: dict, scene, box=None, open_snapshot=None, format1_blocks=None) -> float:
    """Open every snapshot (header only): their one common box side (0: none is periodic, an
    isolated run; ``pipeline.geometry.is_periodic``), and the scene's fields checked against the
    first. ``box``: config ``box`` (headers without a usable BoxSize); ``format1_blocks``: config
    ``format1_blocks`` (the block order of GADGET format-1 files). ``open_snapshot(path)``: how to
    open one (default ``pipeline.snapshot.open(path, box=box, format1_blocks=format1_blocks)``;
    the Plan's, which opens each once)."""
    from . import snapshot
    from .geometry import check_true_box, is_periodic
    boxes = {}
    first = next(iter(snapshots))
    for name, path in snapshots.items():
        try:
            snap = (open_snapshot(path) if open_snapshot else
                    snapshot.open(path, box=box, format1_blocks=format1_blocks))
        except InputError:
            raise
        except Exception as err:  # an unreadable file that the reader did not foresee
            raise InputError(f"cannot read the snapshot: {err}", where=path) from err
        boxes[name] = float(snap.header["BoxSize"]) if is_periodic(snap) else 0.0
        if boxes[name] > 0 and box is None:
            check_true_box(snap, f"{path}: BoxSize", "give the box side in the config key `box`")
        if name == first:   # optional layers the file cannot serve are skipped, as render does
            scene.served(snap, where=path).check(snap, where=path)
    for name, side in boxes.items():
        if not math.isclose(side, boxes[first], rel_tol=1e-9):
            raise InputError(f"BoxSize {side} differs from {boxes[first]} of {snapshots[first]}; "
                             "all frames of one Time Machine must share one box (0: not periodic)",
                             where=f"{snapshots[name]}: BoxSize")
    return boxes[first]


def check_non_periodic(box, matrix, region, huge: bool, where: str) -> None:
    """A non-periodic snapshot (``box`` 0: an isolated run) in the workflow, refused at plan time
    where a job would fail or the frame's shape would wait on the particles: its frame is the
    config region, whose size fixes the frame's shape before any job (the particles' extent is
    only known once the remap has read them; docs/remap.md, Regions); no remap."""
    if box is None or box > 0:
        return
    import numpy as np
    if not np.array_equal(matrix, np.eye(3, dtype=int)):
        raise InputError("the snapshot is not periodic (BoxSize 0 or an isolated run), so it "
                         "cannot be remapped: use the identity matrix, or give the periodic box "
                         "side in the config key `box`", where=f"config: remap ({where})")
    if region is None or region.size is None:
        raise InputError("the snapshot is not periodic (BoxSize 0 or an isolated run): the "
                         "frame's shape cannot be known before the remap reads its particles; "
                         "add the config key `region` with a size in the snapshot's length unit, "
                         "`region: {size: [lx, ly, lz]}` or `region: {radius: r}` (centred on "
                         "the particles; add `center: [x, y, z]` to fix the centre)",
                         where=f"config: region ({where})")
    if huge and region.center is None:
        raise InputError("huge mode frames a non-periodic snapshot by its region alone: add "
                         "`center: [x, y, z]` to the config key `region`",
                         where=f"config: region.center ({where})")


def resolve_matrix(remap: dict):
    """The remap matrix: config remap.matrix, or the best one for remap.shape (pipeline.remap)."""
    from .geometry import resolve_matrix as resolve
    key = "matrix" if "matrix" in remap else "shape"
    try:
        return resolve(**{key: remap[key]})
    except InputError as err:
        raise InputError(err.message, where=f"config: remap.{key} ({err.where})",
                         value=remap[key]) from None


def region_of(config: dict):
    """config region (docs/remap.md, Regions) -> (pipeline.view.Region or None, its CLI options
    for the remap and huge commands)."""
    from .view import Region
    region = Region.parse(config.get("region"), where="config: region")
    if region is None:
        return None, ""
    opts = ([f"--center {region.center}"] if region.auto else
            [f"--center {','.join(repr(v) for v in region.center)}"] if region.center else [])
    opts += [f"--size {','.join(repr(v) for v in region.size)}"] if region.size else []
    return region, " ".join(opts)


MAX_FRAME_SIDE = 2 ** 22   # px per side (a 4-Mpx-wide frame is 17 Tpx); beyond it the plan itself blows up


def frame_shape(resolution: dict, matrix, box, region=None) -> tuple[int, int]:
    """(height, width) of every frame, from config['resolution'] and the frame's sides (the
    cuboid's, or the region's). A side above MAX_FRAME_SIDE (or NaN/inf from a tiny pixel size)
    is an InputError before anything is allocated."""
    from .remap import Remap
    sized = region is not None and region.size is not None
    if "shape" in resolution:
        shape = tuple(resolution["shape"])
    elif "width" in resolution:
        l1, l2 = region.size[:2] if sized else Remap(matrix, 1.0).sides[:2]
        shape = resolution["width"] * l2 / l1, resolution["width"]
    else:
        if box is None and not sized:
            raise InputError("a pixel size needs the box size: give plan.header.BoxSize",
                             where="config: resolution.pixel_size")
        l1, l2 = region.size[:2] if sized else Remap(matrix, box).sides[:2]
        size = resolution["pixel_size"]
        shape = l2 / size, l1 / size
    if not max(shape) <= MAX_FRAME_SIDE:         # (also NaN and inf, before any int())
        raise InputError(f"a frame of {shape[0]:.4g} x {shape[1]:.4g} px: more than {MAX_FRAME_SIDE} px "
                         "per side", where=f"config: resolution ({resolution})")
    if "shape" in resolution:
        from .geometry import check_pixel_aspect     # (a non-periodic run has a sized region)
        l1, l2 = region.size[:2] if sized else Remap(matrix, float(box or 1.0)).sides[:2]
        check_pixel_aspect(l1, l2, shape, where="config: resolution.shape")
        return shape
    if "width" in resolution:
        return max(1, round(shape[0])), shape[1]
    return max(1, math.ceil(shape[0])), max(1, math.ceil(shape[1]))


# -- frames between snapshots (config frames; docs/interpolation.md) ---------------------------
FRAME_ON_SNAPSHOT = 1e-4   # a frame this close to a snapshot (fraction of its pair's interval) is it


@dataclass(frozen=True)
class FrameTime:
    """When one frame of the run is: a snapshot itself (``pair`` None), or interpolated at ``fraction``
    (of ``spacing``) of the way from snapshot ``pair[0]`` to ``pair[1]`` (`pipeline interpolate`)."""
    name: str
    pair: tuple | None = None
    fraction: float = 0.0
    spacing: str = "log_a"


def interpolated_name(a: str, j: int) -> str:
    """The name of the j-th frame (1, 2, ...) interpolated after snapshot ``a``."""
    return f"{a}_i{j:03d}"


def plan_frames(spec, names: list, coordinate=None) -> dict:
    """name -> ``FrameTime`` in time order, for config ``frames`` (None: the snapshots themselves).
    ``between: N``: N frames evenly in ``spacing`` between each pair of consecutive snapshots;
    ``count: K``: K frames in all, evenly in ``spacing`` from the first snapshot to the last,
    ``coordinate`` giving each snapshot's value of the spacing variable (ln a, a or t)."""
    if not spec:
        return {n: FrameTime(n) for n in names}
    spacing = spec.get("spacing", "log_a")
    out: dict = {}
    if "between" in spec:
        n = int(spec["between"])
        for i, a in enumerate(names):
            out[a] = FrameTime(a)
            if i + 1 < len(names):
                for j in range(1, n + 1):
                    name = _check_name(interpolated_name(a, j), names)
                    out[name] = FrameTime(name, (a, names[i + 1]), j / (n + 1), spacing)
    else:
        k = int(spec["count"])
        v = [float(x) for x in coordinate]
        if len(names) < 2:
            raise InputError("frames.count needs at least two snapshots", where="config: frames.count")
        counts: dict = {}
        for q in range(k):
            target = v[0] + (v[-1] - v[0]) * q / (k - 1)
            i = min(max(int(np.searchsorted(v, target, side="right")) - 1, 0), len(v) - 2)
            f = (target - v[i]) / (v[i + 1] - v[i])
            if f <= FRAME_ON_SNAPSHOT or f >= 1 - FRAME_ON_SNAPSHOT:
                name = names[i] if f <= FRAME_ON_SNAPSHOT else names[i + 1]
                out[name] = FrameTime(name)
                continue
            counts[i] = counts.get(i, 0) + 1
            name = _check_name(interpolated_name(names[i], counts[i]), names)
            out[name] = FrameTime(name, (names[i], names[i + 1]), f, spacing)
    return out


def _check_name(name: str, names) -> str:
    if name in names:
        raise InputError(f"the interpolated frame {name!r} would have the name of a snapshot; rename the "
                         "snapshot files", where="config: frames")
    return name


def snapshot_coordinates(epochs, spacing: str, where="config: frames.spacing") -> list:
    """Each snapshot's value of the spacing variable (ln a, a, or cosmic time), checking that
    they increase: the snapshots must be in time order."""
    cosmological = {e.cosmological for e in epochs}
    if len(cosmological) > 1:
        raise InputError("some snapshots are cosmological and some not: not one run", where="config: snapshots")
    if not all(cosmological) and spacing != "time":
        raise InputError("the snapshots are not of a cosmological run: use spacing: time", where=where,
                         value=spacing)
    v = [math.log(e.a) if spacing == "log_a" else e.a if spacing == "a" else e.t for e in epochs]
    for k in range(1, len(v)):
        if not v[k] > v[k - 1]:
            raise InputError(f"{epochs[k].path} is not later than {epochs[k - 1].path}: frames between "
                             "snapshots need them in time order", where=f"config: snapshots[{k}]")
    return v


def reference_snapshot(scene, scene_path, names: list):
    """The snapshot name the scene's reference-normalised layers take their limits from, or None."""
    refs = {layer.limits.reference for layer in scene.reference_layers()}
    if not refs:
        return None
    if len(refs) > 1:
        raise InputError(f"layers name different reference snapshots {sorted(refs)}; "
                         "the workflow takes all limits from one", where=scene_path)
    ref = refs.pop()
    if ref in ("first", "last"):
        return names[0] if ref == "first" else names[-1]
    if ref not in names:
        raise InputError(f"the reference snapshot is not one of the frames ({names[0]} ... "
                         f"{names[-1]})", where=f"{scene_path}: limits.reference", value=ref)
    return ref


def frame_meta(path, matrix, box=None, region=None, scene=None, format1_blocks=None) -> dict:
    """The keys of remap's meta.json that the Time Machine reads (``formats.particles.frame_meta``),
    from the header alone, and ``length_unit_mpc_h``; for a non-periodic snapshot whose ``region``
    leaves the centre or size open, the frame remap makes (around the kernels of the ``scene``'s
    particles: ``geometry.snapshot_view``)."""
    from . import snapshot
    from .formats.particles import frame_meta as meta
    from .geometry import is_periodic, make_view, resolve_region, snapshot_view
    snap = snapshot.open(path, box=box, format1_blocks=format1_blocks)
    periodic = is_periodic(snap)
    region = resolve_region(snap, region, where=str(path))      # center: auto (printed)
    if not periodic and scene is not None and (region is None or region.center is None or region.size is None):
        import contextlib
        import io
        with contextlib.redirect_stderr(io.StringIO()):     # the remap job's log has the notes
            needs = scene.served(snap, where=str(path)).needs()
        needs = {int(t): ["Coordinates"] + [f for f in fields if f != "Coordinates"] for t, fields in needs.items()}
        sph = {t for t, fields in needs.items() if "SmoothingLength" in fields}
        view = snapshot_view(snap, needs, sph, None, matrix, region, where=str(path))
    else:
        view = make_view(snap.header["BoxSize"], periodic=periodic, matrix=matrix,
                         region=region, where=str(path))
    return {**meta(path, snap, view), "length_unit_mpc_h": length_unit_mpc_h(snap)}


def length_unit_mpc_h(snap) -> float:
    """One coordinate length unit in comoving Mpc/h (the Time Machine's scale bar), from the
    units the file records (SWIFT ``Units``, GADGET/AREPO ``UnitLength_in_cm``; GADGET's kpc/h
    where it records none). Units without 1/h (SWIFT's) are multiplied by h."""
    from .constants import MPC_CM
    unit = snap.units["length_cm"] / MPC_CM
    h = snap.header.get("HubbleParam") or 0.0
    return unit if snap.units.get("little_h") or not h > 0 else unit * h


def write_frame_meta(path, matrix, target, box=None, region=None, scene=None, format1_blocks=None) -> None:
    """``frame_meta`` of the snapshot at ``path`` into ``target`` (atomically)."""
    from .atomic import write_text
    write_text(target, json.dumps(frame_meta(path, matrix, box, region, scene, format1_blocks), indent=1,
                                  default=str)
               + "\n")


def frame_meta_job(plan, name, target, log) -> None:
    """The workflow's ``frame_meta`` job (a local rule run in Snakemake's process): the frame's
    metadata, ``target`` named in ``log``; a snapshot unreadable or gone since the plan is the
    reader's one line in ``log`` and this frame's job fails with it (InputError), no traceback."""
    from .errors import os_error_line
    path = plan.snapshots[name]
    try:
        write_frame_meta(path, plan.matrix, target, box=plan.box_override, region=plan.region,
                         scene=plan.scene, format1_blocks=plan.format1_blocks)
        line = None
    except (InputError, OSError) as err:
        line = str(err) if isinstance(err, InputError) else os_error_line(err)
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    Path(log).write_text(f"{target}\n" if line is None else f"error: {line}\n")
    if line is not None:
        raise InputError(line)


class Plan:
    """Everything the rules need, from the validated config, computed once.

    ``bases``: the config files' folders (relative scene paths are looked up there too).
    ``check_headers``: open every snapshot's header (one common box, the scene's fields in the
    first). The Snakemake process that builds the DAG does; a job process (Slurm re-reads the
    Snakefile in every job) reads the first header only, for the geometry — checked already."""

    def __init__(self, config: dict, check_headers: bool = True, bases=()):
        from . import scene as scene_mod
        self.config = config
        self.out = config["output"].rstrip("/")
        # a relative scene path: from the working directory, the config file's folder (``bases``)
        # or the checkout, whichever has it (pipeline.scene.find)
        self.scene_path = scene_mod.find(config["scene"], bases, where="config: scene")
        self.scene = scene_mod.load(self.scene_path)
        self.without_files = config["plan"]["without_files"]
        self.box_override = config.get("box")  # headers without a usable BoxSize (real ICs)
        self._opened = {}                       # path -> Snapshot (open_snapshot)
        from .snapshot.blocks import parse_order   # the block order of GADGET format-1 files
        self.format1_blocks = parse_order(config.get("format1_blocks"), where="config: format1_blocks")
        #: what every command that opens a user's snapshot is told of it: --box, --format1-blocks
        self.open_options = " ".join(
            ([f"--box {self.box_override}"] if self.box_override else [])
            + ([f"--format1-blocks {','.join(self.format1_blocks)}"] if self.format1_blocks else []))
        self.huge = config["huge"]["enabled"]
        self.huge_config = config["huge"]               # ranks, balance, mem_mb_per_rank
        self.accuracy = config["accuracy"]              # the raster's preset (pipeline.raster.PRESETS)
        self.kernel = config.get("kernel")              # None: the snapshot's own kernel
        self.threads = config["threads"]
        self.pyramid_config = config["pyramid"]
        self.tm = config["timemachine"]
        self.synthetic = "snapshots" not in config
        if self.synthetic:
            paths, files = synthetic_snapshots(self.out, config["synthetic"])
        else:
            paths = configured_snapshots(config["snapshots"], self.without_files, must_exist=check_headers)
            files = {p: (snapshot_files(p) if not self.without_files else [p]) for p in paths}
        self.snapshots = by_name(paths)            # name -> path, in time order
        self.snapshot_files = {snapshot_name(p): f for p, f in files.items()}
        self.snapshot_names = list(self.snapshots)  # the snapshots, in time order
        self.box = self._box(check_headers)
        self._frames(config.get("frames"), check_headers)
        self.matrix = resolve_matrix(config["remap"])
        self.matrix_text = ";".join(",".join(str(int(v)) for v in row) for row in self.matrix)
        self.region, self.region_args = region_of(config)
        check_non_periodic(self.box, self.matrix, self.region, self.huge,
                           self.snapshots[self.names[0]] if self.names else "")
        self.height, self.width = frame_shape(config["resolution"], self.matrix, self.box,
                                              self.region)
        self.shape = f"{self.height}x{self.width}"
        self.reference = reference_snapshot(self.scene, self.scene_path, self.snapshot_names)
        self.limits = f"{self.out}/limits.json"
        self._timemachine()
        self.inputs_changed: set = set()   # record_inputs in a dry run: the snapshots changed since

    @property
    def kernel_option(self) -> str:
        """``--kernel NAME`` where config kernel overrides the snapshot's own (raster, huge)."""
        return f"--kernel {shlex.quote(str(self.kernel))}" if self.kernel else ""

    def _frames(self, spec, check_headers: bool) -> None:
        """The frames (config frames): ``names`` in time order, ``frames`` name -> FrameTime; each
        interpolated frame's snapshot is the temp file ``work(name, "snapshot.hdf5")`` made by
        the `interpolate` rule (in ``snapshots``/``snapshot_files`` like a real one)."""
        coordinate = None
        if spec and "count" in spec:
            if self.without_files:
                raise InputError("frames.count needs the snapshots' times: not with plan.without_files "
                                 "(frames.between plans without them)", where="config: frames.count")
            coordinate = snapshot_coordinates(self._epochs(), spec.get("spacing", "log_a"))
        elif spec and check_headers and not self.without_files and not self.synthetic:
            snapshot_coordinates(self._epochs(), spec.get("spacing", "log_a"))   # order and kind only
        self.frames = plan_frames(spec, self.snapshot_names, coordinate)
        self.names = list(self.frames)
        self.interpolated = {n: f for n, f in self.frames.items() if f.pair}
        for name in self.interpolated:
            path = self.work("snapshot.hdf5", name)
            self.snapshots[name] = path
            self.snapshot_files[name] = [path]

    def _epochs(self):
        """Each snapshot's ``pipeline.interpolate.Epoch`` (headers only); the synthetic
        universe's from its config (uniform in a from z_start to z_end)."""
        from . import interpolate
        if self.synthetic:     # the files do not exist yet: their times from the config
            from .snapshot.cosmology import Cosmology
            from .synthetic import Cosmology as Synthetic
            syn, c = self.config["synthetic"], Synthetic()
            cosmo = Cosmology(Omega_m=c.Omega0, Omega_Lambda=c.OmegaLambda, h=c.HubbleParam, source="synthetic")
            n = syn["snapshots"]
            scale = np.linspace(1 / (1 + syn["z_start"]), 1 / (1 + syn["z_end"]), n) if n > 1 else \
                np.array([1 / (1 + syn["z_end"])])
            return [interpolate.Epoch(path=p, code="gadget", cosmological=True, a=float(a), t=cosmo.age_gyr(a),
                                      cosmology=cosmo, length_cm=0, velocity_cm_s=0, box=0, periodic=True,
                                      kernel="cubic", velocity_to_peculiar=1, dxdp=0)
                    for p, a in zip(self.snapshots.values(), scale)]
        return [interpolate.epoch(self.open_snapshot(p)) for p in self.snapshots.values()]

    def open_snapshot(self, path):
        """The snapshot at ``path`` (``pipeline.snapshot.open`` with config ``box``), opened once
        in this process however many of the plan's steps read its header."""
        if path not in self._opened:
            from . import snapshot
            self._opened[path] = snapshot.open(path, box=self.box_override,
                                                  format1_blocks=self.format1_blocks)
        return self._opened[path]

    def snapshot_input(self, name) -> list:
        """The files a frame's first job reads: its snapshot's (an interpolated frame's temp
        snapshot even when planning without files, so that its interpolate job is planned). A
        user's snapshot is stood for by its input record (``input_record``) where the run's start
        wrote one: a snapshot gone meanwhile then fails its own frame's job, with the reader's
        one-line message, instead of stopping the whole run at Snakemake's input check. (A dry
        run writes no record: a snapshot changed since the last is its own input there, so that
        ``-n`` lists its frame.)"""
        if self.without_files and name not in self.interpolated:
            return []
        if self.synthetic or name in self.interpolated or name in self.inputs_changed:
            return self.snapshot_files[name]
        record = self.input_record(name)
        return [record] if os.path.exists(record) else self.snapshot_files[name]

    def interpolate_input(self, name) -> list:
        """What frame ``name``'s interpolate job reads: both snapshots' files (their records)."""
        a, b = self.interpolated[name].pair
        return [] if self.without_files else self.snapshot_input(a) + self.snapshot_input(b)

    # --- the plan's inputs (docs/reliability.md, "Snapshots that change") ---------------------
    def input_record(self, name) -> str:
        """``OUT/inputs/NAME.json``: the files of snapshot ``name`` as this plan found them
        (path, size, modification time in ns), rewritten only when they change, so that
        Snakemake's time check remakes that frame, and only it, when its snapshot changes."""
        return f"{self.out}/inputs/{name}.json"

    @property
    def inputs_summary(self) -> str:
        """``OUT/inputs/plan.json``: the last real run's snapshots, limits' reference, frames."""
        return f"{self.out}/inputs/plan.json"

    def found_inputs(self) -> dict:
        """name -> [[path, size, mtime_ns], ...] of every user snapshot now (a file gone: None)."""
        now = {}
        for name in self.snapshot_names:
            if name in self.interpolated:
                continue
            files = []
            for path in self.snapshot_files[name] or [self.snapshots[name]]:
                try:
                    st = os.stat(path)
                    files.append([path, st.st_size, st.st_mtime_ns])
                except OSError:
                    files.append([path, None, None])
            now[name] = files
        return now

    def record_inputs(self, err, write: bool = True) -> list[str]:
        """Compare the snapshots with the last run's plan (``inputs_summary``) and say what
        changed, one line each, before the run: snapshots gone (their frames leave the Time
        Machine), added, changed (their frames are made again), a new reference frame for the
        limits. ``write`` (the main process of a real run): record this plan's inputs; else (a
        dry run) note the changed ones in ``inputs_changed``. Returns the lines."""
        from .atomic import write_text
        if self.without_files or self.synthetic:
            return []
        now = self.found_inputs()
        try:
            before = json.loads(Path(self.inputs_summary).read_text())
        except (OSError, ValueError):
            before = None
        lines = []
        if isinstance(before, dict) and isinstance(before.get("snapshots"), dict):
            old = before["snapshots"]
            gone = [n for n in old if n not in now]
            added = [n for n in now if n not in old]
            changed = [n for n in now if n in old and old[n] != now[n]]

            def some(names):
                return ", ".join(names[:8]) + (" ..." if len(names) > 8 else "")

            if gone:
                lines.append(f"snapshots: {len(gone)} of the last run's are gone ({some(gone)}): the "
                             f"Time Machine has {len(self.names)} frames now, {before.get('frames', len(old))} before")
            if added:
                lines.append(f"snapshots: {len(added)} added since the last run ({some(added)}): "
                             f"{len(self.names)} frames now")
            if changed:
                lines.append(f"snapshots: {len(changed)} changed since the last run ({some(changed)}): "
                             "their frames are made again")
            if before.get("reference") != self.reference:
                lines.append(f"snapshots: the limits' reference frame is {self.reference} now, "
                             f"{before.get('reference')} before: every frame's colours are made again")
            if not write:
                self.inputs_changed = set(changed)
        for line in lines:
            print(line, file=err)
        if write:
            for name, files in now.items():
                record = self.input_record(name)
                text = json.dumps({"snapshot": self.snapshots[name], "files": files}) + "\n"
                try:
                    same = Path(record).read_text() == text
                except OSError:
                    same = False
                if not same:
                    write_text(record, text)
            write_text(self.inputs_summary, json.dumps({"snapshots": now, "reference": self.reference,
                                                        "frames": len(self.names)}, indent=1) + "\n")
        return lines

    def _box(self, check_headers: bool):
        """The simulation box (length unit), or None where it cannot be known yet."""
        if self.without_files:
            return self.config["plan"]["header"].get("BoxSize")
        if self.synthetic:
            return self.config["synthetic"]["box"]  # `pipeline synth --box`
        if not check_headers:   # a job process: the first snapshot still there (all share one box)
            from .geometry import is_periodic
            first = next((n for n in self.snapshot_names if self.snapshot_files[n]), self.snapshot_names[0])
            snap = self.open_snapshot(self.snapshots[first])
            return float(snap.header["BoxSize"]) if is_periodic(snap) else 0.0
        return common_box(self.snapshots, self.scene, self.box_override, self.open_snapshot,
                          self.format1_blocks)

    def _timemachine(self) -> None:
        """The Time Machine's levels and video-tile rows (pipeline.video.Layout)."""
        from .video import Layout, dataset_id
        tm = self.tm
        try:
            lay = Layout(width=self.width, height=self.height, video_width=tm["video_width"],
                         video_height=tm["video_height"], tile_stride=tm["tile_stride"])
        except InputError as err:                # name the config keys, not the CLI flags
            raise InputError(err.message, where="config: timemachine.video_width, video_height, tile_stride",
                             value=f"{tm['video_width']}x{tm['video_height']}, stride {tm['tile_stride']}") from None
        self.video_rows = [(level, row) for level in range(lay.nlevels)
                           for row in range(lay.level_info[level]["rows"])]
        self.video_cols = [lay.level_info[level]["cols"] for level in range(lay.nlevels)]
        self.dataset = dataset_id(tm["video_width"], tm["video_height"], tm["fps"], tm["crf"])
        self.video_size = f"{tm['video_width']}x{tm['video_height']}"
        self.tm_dir = f"{self.out}/timemachine"
        self.frame_list = f"{self.out}/pyramids/frames.txt"  # every frame's pyramid, in order

    # -- memory estimates (MiB) for the jobs' resources ---------------------------------------
    @property
    def frame_mb(self) -> int:
        """One float32 channel of a frame."""
        return math.ceil(self.height * self.width * 4 / 2**20)

    @property
    def map_channels(self) -> int:
        """The raster's channels: a mass map and one mean per shown field, per particle type."""
        return sum(1 + len(f) for f in self.scene.raster_quantities().values())

    @property
    def layers(self) -> int:
        return len(self.scene.sph_layers)

    # -- the files between stages (docs/stages.md) --------------------------------------------
    def work(self, name, snap="{snap}") -> str:
        """A per-frame intermediate file under OUT/work/."""
        return f"{self.out}/work/{snap}.{name}"

    def frame_image(self, snap="{snap}") -> str:
        """A frame's image (the composite stage's 8/16-bit PNG)."""
        return f"{self.out}/frames/{snap}.png"

    def log(self, rule, key="{snap}") -> str:
        return f"{self.out}/logs/{rule}/{key}.log"

    def bench(self, rule, key="{snap}") -> str:
        return f"{self.out}/benchmarks/{rule}/{key}.tsv"

    def pyramid(self, snap="{snap}") -> str:
        """A frame's Deep Zoom descriptor (written last: it marks the finished pyramid)."""
        return f"{self.out}/pyramids/{snap}.dzi"

    def pyramid_tiles(self, snap="{snap}") -> str:
        return f"{self.out}/pyramids/{snap}_files"

    def meta(self, snap="{snap}") -> str:
        """A frame's metadata (redshift, time, extent), the frame_meta job's, from the header: a
        small file of its own, so remap's particles folder can be temp()."""
        return self.work("meta.json", snap)

    def meta_input(self, snap="{snap}") -> str:
        """What a job reading a frame's ``meta`` depends on (the file itself)."""
        return self.meta(snap)

    # -- disk and memory (pipeline.budget) ----------------------------------------------------
    @property
    def keep(self) -> tuple:
        """Intermediates kept after the run (config keep); the others are temp()."""
        return tuple(self.config.get("keep", ()))

    @property
    def budget(self):
        from .budget import Budget
        percentile = sum(1 for layer in self.scene.sph_layers
                         if layer.limits.method == "percentile" and not layer.limits.reference)
        particles = self.config["synthetic"]["n"] ** 3 if self.synthetic else None
        return Budget(self.height, self.width, self.map_channels, self.layers, percentile,
                      particles=particles, tile_size=self.pyramid_config["tile_size"],
                      keep=self.keep)

    # -- time per job (pipeline.budget: seconds, runtime_minutes) ------------------------------
    def snapshot_mb(self, snap: str) -> float:
        """MiB of frame ``snap``'s snapshot files (those there now; an interpolated frame's
        temp snapshot, before it is written, as its earlier snapshot; the synthetic universe's,
        before synth has written them, n^3 particles at the table's bytes per particle)."""
        from .budget import rates
        files = self.snapshot_files.get(snap) or []
        total = sum(os.stat(p).st_size for p in files if os.path.exists(p))
        if total == 0 and snap in self.interpolated:
            return self.snapshot_mb(self.interpolated[snap].pair[0])
        if total == 0 and self.synthetic:
            return self.config["synthetic"]["n"] ** 3 * rates()["synthetic_bytes_per_particle"] / 2**20
        return total / 2**20

    def stage_units(self, stage: str, key: str | None = None) -> dict:
        """The sizes that a ``stage`` job's time grows with, for its wildcard ``key`` (a frame's
        name; a video job's "L{level}_R{row}"): pixels of the frame, map pixels (x channels),
        layer pixels (x sph layers), MiB of the frame's snapshot, particles written, pixels
        encoded, videos; the rates per unit are the runtime table's (pipeline/budget.py)."""
        px = self.height * self.width
        if stage == "synth":
            syn = self.config["synthetic"]
            return {"particles": syn["n"] ** 3 * syn["snapshots"]}
        if stage == "interpolate":
            return {"snapshot_mb": sum(self.snapshot_mb(s) for s in self.interpolated[key].pair)}
        if stage == "remap":
            return {"snapshot_mb": self.snapshot_mb(key)}
        if stage == "raster":
            return {"snapshot_mb": self.snapshot_mb(key), "map_px": px * self.map_channels}
        if stage in ("limits", "pyramid"):
            return {"pixels": px}
        if stage == "colormap":
            return {"layer_px": px * self.layers}
        if stage == "composite":
            return {"layer_px": px * self.layers, "snapshot_mb": self.snapshot_mb(key)}
        if stage == "video":
            level = int(re.match(r"L(\d+)_R\d+$", key)[1])
            w, h = self.tm["video_width"], self.tm["video_height"]
            return {"video_px": len(self.names) * self.video_cols[level] * w * h}
        if stage == "timemachine":
            return {"videos": sum(self.video_cols[level] for level, _ in self.video_rows)}
        raise KeyError(stage)

    def stage_seconds(self, stage: str, key: str | None = None) -> float:
        """Estimated seconds of one ``stage`` job's command (huge: the staged chain remap ...
        pyramid shared by its ranks, each rank paying every stage's start)."""
        from .budget import rates, seconds
        if stage in ("huge", "huge_reference"):   # each rank starts every stage, and does 1/ranks
            ranks = max(1, int(self.huge_config["ranks"]))
            starts = sum(rates()["stages"][s]["start_s"] for s in self.FRAME_CHAIN)
            work = sum(seconds(s, self.stage_units(s, key)) for s in self.FRAME_CHAIN) - starts
            return starts + work / ranks
        return seconds(stage, self.stage_units(stage, key))

    #: a frame's chain of per-frame jobs, in order (a group job runs a stretch of it)
    FRAME_CHAIN = ("remap", "raster", "colormap", "composite", "pyramid")

    def runtime(self, stages, key: str | None = None, attempt: int = 1) -> int:
        """Minutes of Slurm time limit for one job running ``stages`` (several: a group job)
        for ``key``, on its ``attempt`` (pipeline.budget.runtime_minutes)."""
        from .budget import runtime_minutes
        return runtime_minutes(sum(self.stage_seconds(s, key) for s in stages), attempt)

    # -- the order jobs run in (docs/workflow.md, "Frames in flight") --------------------------
    CHAIN = ("remap", "pyramid", "raster", "colormap", "composite", "limits")

    def priority(self, stage: str, snap: str | None = None) -> int:
        """The Snakemake priority of a frame's ``stage`` job: a later stage of the chain that
        holds intermediates (remap → raster → colormap → composite) always outranks an earlier
        one, and within a stage the reference frame (whose maps give the limits every colormap
        waits for) comes first, then the frames in time order. A free job slot so goes to the
        next step of a frame already started rather than to a new frame, which bounds the
        frames in flight by the job slots (``frames_in_flight``). ``pyramid`` (its input, the
        frame, is kept) ranks above starting a new frame, below finishing one; ``limits`` above
        all."""
        frames = len(self.names)
        if stage == "limits" or snap is None:
            rank = 0
        elif snap == self.reference:
            rank = 0
        else:
            rank = 1 + self.names.index(snap)
        return self.CHAIN.index(stage) * (frames + 2) + (frames + 1 - rank)

    def frames_in_flight(self, cores: int, nodes: int | None = None) -> int:
        """The most frames whose intermediates are on disk at once: one per job slot
        (``cores // threads`` here, or ``nodes``: Snakemake's --jobs on a cluster), never more
        than the frames there are. A frame starts (its remap) only in a free slot when no
        started frame's next job is ready (``priority``: those outrank it), and every frame but
        the reference waits for the limits before it starts (remap.smk), so no started frame
        ever waits on another: each in-flight frame holds a slot or takes the next free one.
        Frames whose chain failed (``--keep-going``) keep their intermediates on top of this."""
        slots = nodes if nodes else max(1, cores // max(1, min(self.threads, cores)))
        return max(1, min(len(self.names), slots))

    def huge_report(self, snap="{snap}") -> str:
        """Stripes, particles per stripe, load imbalance and seconds per stage of a huge job."""
        return f"{self.out}/pyramids/{snap}.huge.json"

    def tm_row(self, level="{level}", row="{row}") -> str:
        """The folder of one row of video tiles, <dataset>/<level>/<row>/<col>.mp4."""
        return f"{self.tm_dir}/{self.dataset}/{level}/{row}"
