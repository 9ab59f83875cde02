# Helpers shared by the files in workflow/rules: the snapshot list, the frame geometry, the Time Machine
# layout and the paths of every file between stages. Everything here runs once, when Snakemake
# builds the DAG, and refuses bad input (pipeline.errors.InputError naming the key or file)
# before any job starts.

import glob as _glob
import math
import os
import re
import shlex
import sys

from pipeline import scene as scene_mod
from pipeline.errors import InputError

# Jobs run the `pipeline` command of the Python that runs Snakemake (the project's .venv),
# whether or not that environment is activated: its bin/ goes first on the jobs' PATH (Slurm
# jobs inherit it too: sbatch exports the environment). --sdm conda puts ENV's first instead.
envvars:
    "PATH",


os.environ["PATH"] = os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "")])
ENV = "../envs/pipeline.yaml"


def q(value):
    """Shell-quote a value for a rule's shell command."""
    return shlex.quote(str(value))


OUT = config["output"].rstrip("/")
SCENE = config["scene"]
PLAN_ONLY = config["plan"]["without_files"]
BOX_OVERRIDE = config.get("box")  # for headers without a usable BoxSize (real ICs: BoxSize 0)
HUGE = config["huge"]["enabled"]
THREADS = config["threads"]
PYR = config["pyramid"]
TM = config["timemachine"]

# A multi-file GADGET snapshot is snap_007.0 ... snap_007.N (HDF5: snap_007.0.hdf5 ...).
_PART = re.compile(r"^(?P<prefix>.+?)\.(?P<part>\d+)(?P<hdf5>\.hdf5)?$")


def _snapshot_name(path):
    """The {snap} wildcard of a snapshot: its file stem (snap_007 for snap_007.hdf5, ic.dat -> ic;
    a multi-file snapshot is named by its prefix already)."""
    root, ext = os.path.splitext(os.path.basename(path))
    return root if ext and not ext[1:].isdigit() else root + ext


def _snapshot_path(f):
    """A file found by a glob -> the snapshot path: a part snap_007.K of a multi-file snapshot
    (snap_007.0 exists) stands for its prefix snap_007."""
    m = _PART.match(f)
    if m and os.path.exists(f"{m['prefix']}.0{m['hdf5'] or ''}"):
        return m["prefix"]
    return f


def snapshot_files(path):
    """The files that make up the snapshot at ``path`` (a file, or a multi-file prefix)."""
    if os.path.isfile(path):
        return [path]
    parts = [(int(m["part"]), f) for f in _glob.glob(_glob.escape(path) + ".*")
             if (m := _PART.match(f)) and m["prefix"] == path]
    return [f for _, f in sorted(parts)]


def _configured_snapshots():
    """config['snapshots'] (list or glob) -> ordered snapshot paths. Refuses a glob that matches
    nothing, a path that does not exist and two snapshots with the same name."""
    spec = config["snapshots"]
    if isinstance(spec, str):
        if PLAN_ONLY:
            raise InputError("planning without files needs an explicit list of snapshot paths, "
                             "not a glob", where="config: snapshots", value=spec)
        files = [f for f in _glob.glob(spec) if os.path.isfile(f)]
        if not files:
            raise InputError("the glob matches no file", where="config: snapshots", value=spec)
        paths = list(dict.fromkeys(_snapshot_path(f) for f in sorted(files)))
    else:
        paths = list(spec)
    if not PLAN_ONLY:
        for k, p in enumerate(paths):
            if not snapshot_files(p):
                raise InputError("no such snapshot file (nor multi-file parts .0, .1, ...)",
                                 where=f"config: snapshots[{k}]", value=p)
    return paths


def _synthetic_snapshots():
    """The snapshots `pipeline synth` writes for config['synthetic'] (docs/stages.md, synth)."""
    syn = config["synthetic"]
    ext = ".hdf5" if syn["format"] == "hdf5" else ""
    paths, files = [], {}
    for i in range(syn["snapshots"]):
        path = f"{OUT}/snapshots/snap_{i:03d}{ext}"
        paths.append(path)
        files[path] = ([path] if syn["files"] == 1 else
                       [f"{OUT}/snapshots/snap_{i:03d}.{k}{ext}" for k in range(syn["files"])])
    return paths, files


if "snapshots" in config:
    SYNTHETIC = False
    _paths = _configured_snapshots()
    _files = {p: (snapshot_files(p) if not PLAN_ONLY else [p]) for p in _paths}
else:
    SYNTHETIC = True
    _paths, _files = _synthetic_snapshots()

# name -> snapshot path (as `pipeline.snapshot.open` takes it), in time order.
SNAPSHOTS = {}
for _k, _p in enumerate(_paths):
    _name = _snapshot_name(_p)
    if _name in SNAPSHOTS:
        raise InputError(f"two snapshots are both named {_name!r} ({SNAPSHOTS[_name]} and {_p}); "
                         "frames are named by file stem", where=f"config: snapshots[{_k}]")
    SNAPSHOTS[_name] = _p
SNAPSHOT_FILES = {_snapshot_name(p): f for p, f in _files.items()}
NAMES = list(SNAPSHOTS)


def _open_snapshots():
    """Open every snapshot (header only): one common box, and the scene's fields available in the
    first one. Runs in the main Snakemake process only (a job reads the first header only)."""
    from pipeline import snapshot

    boxes = {}
    for name, path in SNAPSHOTS.items():
        try:
            snap = snapshot.open(path, box=BOX_OVERRIDE)
        except InputError:
            raise
        except Exception as err:  # an unreadable file that the reader did not foresee
            raise InputError(f"cannot read the snapshot: {err}", where=path) from err
        boxes[name] = float(snap.header["BoxSize"])
        if not boxes[name] > 0:
            raise InputError("the header's BoxSize is 0 and no periodic box could be inferred; "
                             "give the box side in the config key `box`", where=f"{path}: BoxSize")
        if name == NAMES[0]:
            SCENE_SPEC.check(snap, where=path)
    first = NAMES[0]
    for name, box in boxes.items():
        if not math.isclose(box, boxes[first], rel_tol=1e-9):
            raise InputError(f"BoxSize {box} differs from {boxes[first]} of {SNAPSHOTS[first]}; "
                             "all frames of one Time Machine must share one box",
                             where=f"{SNAPSHOTS[name]}: BoxSize")
    return boxes[first]


def _box_size():
    """The simulation box (length unit), or None where it cannot be known at DAG time."""
    if PLAN_ONLY:
        return config["plan"]["header"].get("BoxSize")
    if SYNTHETIC:
        return config["synthetic"]["box"]  # `pipeline synth --box`
    if not workflow.is_main_process:  # a job: the main process has checked every header
        from pipeline import snapshot

        return float(snapshot.open(SNAPSHOTS[NAMES[0]], box=BOX_OVERRIDE).header["BoxSize"])
    return _open_snapshots()


def _matrix():
    """The remap matrix: config remap.matrix, or the best one for remap.shape (pipeline.remap)."""
    from pipeline.remap import resolve_matrix

    remap = config["remap"]
    key = "matrix" if "matrix" in remap else "shape"
    try:
        return resolve_matrix(**{key: remap[key]})
    except InputError as err:
        raise InputError(err.message, where=f"config: remap.{key} ({err.where})",
                         value=remap[key]) from None


def _frame_shape(matrix, box):
    """(height, width) of every frame, from config['resolution'] and the cuboid's sides."""
    res = config["resolution"]
    if "shape" in res:
        return tuple(res["shape"])
    from pipeline.remap import Remap

    if "width" in res:
        l1, l2, _ = Remap(matrix, 1.0).sides
        return max(1, round(res["width"] * l2 / l1)), res["width"]
    if box is None:
        raise InputError("a pixel size needs the box size: give plan.header.BoxSize",
                         where="config: resolution.pixel_size")
    l1, l2, _ = Remap(matrix, box).sides
    return max(1, math.ceil(l2 / res["pixel_size"])), max(1, math.ceil(l1 / res["pixel_size"]))


SCENE_SPEC = scene_mod.load(SCENE)
BOX = _box_size()
MATRIX = _matrix()
MATRIX_TEXT = ";".join(",".join(str(int(v)) for v in row) for row in MATRIX)
HEIGHT, WIDTH = _frame_shape(MATRIX, BOX)
SHAPE = f"{HEIGHT}x{WIDTH}"


# --- the scene's cross-frame dependency: normalisation limits from a reference snapshot -------

def _reference_snapshot():
    """The snapshot name the scene's reference-normalised layers take their limits from, or None."""
    layers = SCENE_SPEC.reference_layers()
    refs = {layer.limits.reference for layer in layers}
    if not refs:
        return None
    if len(refs) > 1:
        raise InputError(f"layers name different reference snapshots {sorted(refs)}; "
                         "the workflow takes all limits from one", where=SCENE)
    ref = refs.pop()
    if ref in ("first", "last"):
        return NAMES[0] if ref == "first" else NAMES[-1]
    if ref not in SNAPSHOTS:
        raise InputError(f"the reference snapshot is not one of the frames ({NAMES[0]} ... "
                         f"{NAMES[-1]})", where=f"{SCENE}: limits.reference", value=ref)
    return ref


REFERENCE = _reference_snapshot()
LIMITS = f"{OUT}/limits.json"

# Memory estimates (MiB) for the jobs' resources: one float32 channel of a frame, the
# raster's channels (a mass map and one mean per shown field, per particle type) and the layers.
FRAME_MB = math.ceil(HEIGHT * WIDTH * 4 / 2**20)
MAP_CHANNELS = sum(1 + len(f) for f in SCENE_SPEC.raster_quantities().values())
LAYERS = len(SCENE_SPEC.sph_layers)


# --- paths of the files between stages (docs/stages.md) ---------------------------------------

def work(name, snap="{snap}"):
    """A per-frame intermediate file under OUT/work/."""
    return f"{OUT}/work/{snap}.{name}"


def frame(snap="{snap}"):
    return f"{OUT}/frames/{snap}.png"


def log(rule, key="{snap}"):
    return f"{OUT}/logs/{rule}/{key}.log"


def bench(rule, key="{snap}"):
    return f"{OUT}/benchmarks/{rule}/{key}.tsv"


def pyramid(snap="{snap}"):
    """A frame's Deep Zoom descriptor (written last: it marks the finished pyramid)."""
    return f"{OUT}/pyramids/{snap}.dzi"


def pyramid_tiles(snap="{snap}"):
    return f"{OUT}/pyramids/{snap}_files"


def meta(snap="{snap}"):
    """A frame's metadata (redshift, time, extent): remap's, inside its particles folder; in huge
    mode (no particles folder) the frame_meta job's."""
    return work("meta.json", snap) if HUGE else f"{work('particles', snap)}/meta.json"


def huge_report(snap="{snap}"):
    """Stripes, particles per stripe, load imbalance and seconds per stage of a huge job."""
    return f"{OUT}/pyramids/{snap}.huge.json"


def frame_meta_json(path, target):
    """Write the keys of remap's meta.json that the Time Machine reads, from the header alone."""
    import json

    from pipeline import snapshot
    from pipeline.atomic import write_text
    from pipeline.remap import Remap

    header = snapshot.open(path, box=BOX_OVERRIDE).header
    remap = Remap(MATRIX, header["BoxSize"])
    meta = {"snapshot": path, "box": remap.box, "matrix": remap.matrix.tolist(),
            "sides": list(remap.sides), "extent": list(remap.extent),
            "redshift": header.get("Redshift"), "time": header.get("Time"), "header": header}
    write_text(target, json.dumps(meta, indent=1, default=str) + "\n")


# --- the Time Machine: layout of levels and video-tile rows (pipeline.video.Layout) ------------

def _layout():
    from pipeline.video import Layout, dataset_id

    lay = Layout(width=WIDTH, height=HEIGHT, video_width=TM["video_width"],
                 video_height=TM["video_height"], tile_stride=TM["tile_stride"])
    rows = [(level, row) for level in range(lay.nlevels)
            for row in range(lay.level_info[level]["rows"])]
    dataset = dataset_id(TM["video_width"], TM["video_height"], TM["fps"], TM["crf"])
    return rows, dataset


VIDEO_ROWS, DATASET = _layout()
VIDEO_SIZE = f"{TM['video_width']}x{TM['video_height']}"
VIDEO_THREADS = TM["encoders"]
TM_DIR = f"{OUT}/timemachine"
FRAME_LIST = f"{OUT}/pyramids/frames.txt"  # every frame's pyramid, in time order


def tm_row(level="{level}", row="{row}"):
    """The folder of one row of video tiles, <dataset>/<level>/<row>/<col>.mp4."""
    return f"{TM_DIR}/{DATASET}/{level}/{row}"


# config kernel: the raster's SPH kernel where it overrides the snapshot's own (raster, huge).
KERNEL_OPTION = f"--kernel {q(config['kernel'])}" if config.get("kernel") else ""

# huge mode: `pipeline huge` options shared by its two rules (raster.smk).
HUGE_RANKS = config["huge"]["ranks"]
HUGE_MEM_PER_RANK = config["huge"]["mem_mb_per_rank"]
HUGE_OPTIONS = " ".join([
    f"--shape {SHAPE}", f"--matrix {q(MATRIX_TEXT)}", f"--accuracy {q(config['accuracy'])}",
    f"--tile-size {PYR['tile_size']}", f"--overlap {PYR['overlap']}", f"--format {PYR['format']}",
    f"--threads {THREADS}", f"--balance {config['huge']['balance']}", KERNEL_OPTION])
