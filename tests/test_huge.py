"""``pipeline huge`` under a real ``mpiexec -n 1|2|4``: the still's tiles (and frame) are byte for
byte those of the single-process ``pipeline render`` + ``pipeline pyramid``; a failing rank stops
every rank with its error; the report gives η and every stage's time per rank.

The data is a 4-file synthetic GADGET-2 snapshot (pipeline.synthetic), so ranks read disjoint
files out of order and the exchange must restore the global particle order.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / ".venv" / "bin"
MATRIX = "1,1,0;0,1,0;0,0,1"
SHAPE = "520x400"
TILE = "16"

pytestmark = pytest.mark.mpi


def _mpiexec():
    exe = VENV / "mpiexec"
    found = str(exe) if exe.exists() else shutil.which("mpiexec")
    if found is None:
        pytest.skip("mpiexec is not installed (pip install mpich into the venv)")
    return found


def huge(n, *args, timeout=240):
    cmd = [_mpiexec(), "-n", str(n), sys.executable, "-m", "pipeline", "huge", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def pipeline(*args):
    res = subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)], capture_output=True,
                         text=True, timeout=240, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    return res


def tiles(dzi: Path) -> dict:
    root = dzi.with_name(dzi.stem + "_files")
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.png"))}


EXTREMES_SCENE = """
name: extremes
layers:
  - {name: gas, kind: sph, species: gas, field: density, colormap: inferno,
     limits: {method: extremes}}
  - {name: sfr, kind: sph, species: gas, field: StarFormationRate,
     colormap: [[0.0, 0.0, 0.35, 0.0], [0.0, 0.05, 0.55, 0.9]], limits: {method: extremes}}
  - {name: stars, kind: points, species: stars, color: white, size: 2.0, opacity: 0.8}
  - {name: bh, kind: circles, species: bh, color: lime, radius: {by: fixed, scale: 9}}
"""


@pytest.fixture(scope="module")
def universe(tmp_path_factory):
    from pipeline import scene, synthetic
    base = tmp_path_factory.mktemp("huge")
    (base / "extremes.yaml").write_text(EXTREMES_SCENE)
    needs = {}
    for s in (scene.load("demo"), scene.load(base / "extremes.yaml")):
        for p, names in s.needs().items():
            needs.setdefault(p, []).extend(n for n in names if n not in needs.get(p, []))
    snap = synthetic.universe(base / "u", needs, n=20, snapshots=1, nfiles=4, workers=1)[0]
    assert len(list((base / "u").glob("snap_000.*"))) == 4
    return base, snap


def reference(base, snap, scene, name, *extra):
    """The single-process still: pipeline render, then pipeline pyramid of its frame."""
    png = base / f"{name}.png"
    if not png.exists():
        pipeline("render", snap, "--scene", scene, "--shape", SHAPE, "--matrix", MATRIX,
                 "--out", png, "--quiet", *extra)
        pipeline("pyramid", png, "--out", base / f"{name}.dzi", "--tile-size", TILE)
    return png, base / f"{name}.dzi"


def check_identical(res, out: Path, frame: Path, ref_png: Path, ref_dzi: Path):
    assert res.returncode == 0, res.stderr
    assert frame.read_bytes() == ref_png.read_bytes()
    got, want = tiles(out), tiles(ref_dzi)
    assert len(want) > 100 and set(got) == set(want)
    assert [k for k in want if got[k] != want[k]] == []
    assert out.read_text() == ref_dzi.read_text()


@pytest.mark.parametrize("n", [1, 2, 4])
def test_bit_identical_to_render_for_1_2_4_ranks(universe, tmp_path, n):
    base, snap = universe
    ref_png, ref_dzi = reference(base, snap, "demo", "demo")
    out, frame = tmp_path / "still.dzi", tmp_path / "still.png"
    # 520 rows in blocks of 16·2^2 = 64 rows: 9 blocks, so 4 ranks get stripes of unequal height
    res = huge(n, snap, "--scene", "demo", "--shape", SHAPE, "--matrix", MATRIX, "--out", out,
               "--frame-out", frame, "--tile-size", TILE, "--local-levels", 2 if n > 1 else 0,
               "--chunk-mb", 0.6)    # chunks of ~24 rows: several per stripe
    check_identical(res, out, frame, ref_png, ref_dzi)
    report = json.loads((tmp_path / "still.huge.json").read_text())
    assert report["ranks"] == n and len(report["stripes"]) == n
    counts = report["particles_per_stripe"]
    assert report["eta"] == pytest.approx(max(counts) / np.mean(counts))
    for stage in ("read", "remap", "exchange", "raster", "colour", "points", "tiles"):
        assert len(report["seconds_per_rank"][stage]) == n
        assert all(t >= 0 for t in report["seconds_per_rank"][stage])
    assert max(report["seconds_per_rank"]["raster"]) > 0
    assert all(r > 0 for r in report["peak_rss_mib_per_rank"])
    # every file was read by exactly one rank
    files = [f for per_rank in report["files_per_rank"] for f in per_rank]
    assert sorted(files) == sorted(str(p) for p in (base / "u").glob("snap_000.*"))
    # stripes tile the image at multiples of the alignment
    edges = [a for a, _ in report["stripes"]] + [report["stripes"][-1][1]]
    assert edges[0] == 0 and edges[-1] == 520
    assert all(e % report["stripe_alignment"] == 0 for e in edges[:-1])


def test_kernel_flag_is_bit_identical_to_render(universe, tmp_path):
    """--kernel reaches every rank's raster: 2 ranks with Wendland C6 give render's still with
    the same kernel, bit for bit, and not the cubic's."""
    base, snap = universe
    ref_png, ref_dzi = reference(base, snap, "demo", "demo-wendland6", "--kernel", "wendland6")
    out, frame = tmp_path / "still.dzi", tmp_path / "still.png"
    res = huge(2, snap, "--scene", "demo", "--shape", SHAPE, "--matrix", MATRIX, "--out", out,
               "--frame-out", frame, "--tile-size", TILE, "--kernel", "wendland6")
    check_identical(res, out, frame, ref_png, ref_dzi)
    assert frame.read_bytes() != reference(base, snap, "demo", "demo")[0].read_bytes()


def test_extremes_limits_equal_stripes_and_limits_file(universe, tmp_path):
    """Global min/max reductions, a mass-weighted field layer, fixed-size circles and points
    across stripe boundaries, --balance equal; then the limits written by --limits-out fed back
    through --limits give the same image again."""
    base, snap = universe
    scene = base / "extremes.yaml"
    ref_png, ref_dzi = reference(base, snap, scene, "extremes")
    out, frame, lim = tmp_path / "x.dzi", tmp_path / "x.png", tmp_path / "limits.json"
    res = huge(2, snap, "--scene", scene, "--shape", SHAPE, "--matrix", MATRIX, "--out", out,
               "--frame-out", frame, "--tile-size", TILE, "--local-levels", 3,
               "--balance", "equal", "--limits-out", lim)
    check_identical(res, out, frame, ref_png, ref_dzi)
    limits = json.loads(lim.read_text())
    assert set(limits) == {"gas", "sfr"} and 0 < limits["gas"]["vmin"] < limits["gas"]["vmax"]
    report = json.loads((tmp_path / "x.huge.json").read_text())
    assert report["balance"] == "equal"
    assert report["stripes"] == [[0, 256], [256, 520]]


def test_reference_limits_file(universe, tmp_path):
    """Layers with a reference snapshot take --limits, exactly as pipeline render --limits."""
    base, snap = universe
    lim = tmp_path / "ref.json"
    lim.write_text(json.dumps({"gas": {"vmin": 1e-10, "vmax": 1e-8, "mmin": 0.01, "mmax": 1.0}}))
    ref_png, ref_dzi = reference(base, snap, "demo", "demo_limits", "--limits", lim)
    out, frame = tmp_path / "l.dzi", tmp_path / "l.png"
    res = huge(2, snap, "--scene", "demo", "--shape", SHAPE, "--matrix", MATRIX, "--out", out,
               "--frame-out", frame, "--tile-size", TILE, "--limits", lim)
    check_identical(res, out, frame, ref_png, ref_dzi)
    assert json.loads((tmp_path / "l.huge.json").read_text())["seconds_max"]["limits"] == 0



def test_box_for_real_ics_with_box_size_0(shared_data, tmp_path):
    """Real GADGET ICs have BoxSize 0 in the header: --box gives the side, as pipeline render --box."""
    snap = shared_data / "lcdm_gas_littleendian.dat"
    ref_png, ref_dzi = reference(tmp_path, snap, "demo", "ics", "--box", 50000)
    out, frame = tmp_path / "b.dzi", tmp_path / "b.png"
    res = huge(2, snap, "--scene", "demo", "--shape", SHAPE, "--matrix", MATRIX, "--out", out,
               "--frame-out", frame, "--tile-size", TILE, "--local-levels", 2, "--box", 50000)
    check_identical(res, out, frame, ref_png, ref_dzi)
    assert "BoxSize is 0" not in res.stderr      # the side came from --box, not inferred

def _corrupt_position(path: Path, index: int) -> None:
    from pipeline.snapshot.gadget import GadgetFile
    entry = GadgetFile(path).index()["POS"]
    with open(path, "r+b") as f:
        f.seek(entry.offset + index * 12)
        f.write(np.array([np.nan], np.float32).tobytes())


def test_a_bad_particle_in_one_file_stops_every_rank(universe, tmp_path):
    base, _ = universe
    bad = tmp_path / "bad"
    shutil.copytree(base / "u", bad)
    _corrupt_position(bad / "snap_000.3", 5)
    out = tmp_path / "b.dzi"
    res = huge(4, bad / "snap_000", "--scene", "demo", "--shape", SHAPE, "--out", out,
               "--tile-size", TILE, timeout=120)
    assert res.returncode != 0
    # the reader checks Coordinates as it reads them (docs/formats.md, "Validation")
    assert "snap_000.3" in res.stderr and "block POS[5]" in res.stderr, res.stderr
    assert "stage read" in res.stderr
    assert res.stderr.count("error:") == 1          # reported once, by rank 0
    assert not out.exists() and not list(tmp_path.glob("*_files*")) and \
        not list(tmp_path.glob(".b_files*"))


def test_an_unreadable_file_stops_every_rank(universe, tmp_path):
    base, _ = universe
    bad = tmp_path / "trunc"
    shutil.copytree(base / "u", bad)
    victim = bad / "snap_000.1"
    victim.write_bytes(victim.read_bytes()[:20000])
    res = huge(2, bad / "snap_000", "--scene", "demo", "--shape", SHAPE, "--out",
               tmp_path / "t.dzi", timeout=120)
    assert res.returncode != 0
    assert "snap_000.1" in res.stderr and "truncated" in res.stderr, res.stderr


def test_bad_arguments_are_refused_before_reading(universe, tmp_path):
    _, snap = universe
    res = huge(2, snap, "--scene", "demo", "--shape", SHAPE, "--out", tmp_path / "x.png")
    assert res.returncode == 2 and ".dzi" in res.stderr
    res = huge(2, snap, "--scene", "demo", "--shape", "64x400", "--out", tmp_path / "x.dzi",
               "--tile-size", TILE, "--local-levels", 3)
    assert res.returncode == 2 and "--local-levels" in res.stderr
    res = huge(1, snap, "--scene", "demo", "--shape", "10000x9000", "--out", tmp_path / "x.dzi")
    assert res.returncode == 2 and "--limits" in res.stderr   # percentile of 9e7 px: needs a file
