"""Seeded fuzzing of the snapshot readers (docs/reliability.md, "Snapshot readers").

Mutants of every format — GADGET format 1 and 2 in both byte orders and GADGET-4 HDF5 from the
synthetic writer, SWIFT, AREPO (TNG-chunked and the shared piece), GIZMO, and the real files of
../shared/data — are read by a worker process, each read under a time bound. Asserted: only
InputError escapes; no crash (the worker dies of no signal); no hang (each read within
BOUND_S); no non-finite value from a checked field. Mutations: byte flips, truncations at and
between record boundaries, record markers, binary header values, NaN/inf/negative/huge values
in checked fields, attribute type/shape changes, deleted/renamed datasets and groups, a dataset
where a group belongs. ``GAEPSI_FUZZ_SCALE`` multiplies the tries (``make fuzz``: 20×);
``GAEPSI_FUZZ_REPORT=file.json`` writes the figures (tries per category, outcomes).
"""
from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import sys
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.fuzz

BOUND_S = 20.0          # one read of one small mutant; a hang is a defect
SEED = 20261217
CHECKED = ("Coordinates", "Masses", "SmoothingLength", "Density", "InternalEnergy", "Temperature")
BAD_VALUES = (np.nan, np.inf, -np.inf, -1.0, -1e30, 1e38, 0.0, 1e-300)


# -- the worker: reads mutants, one JSON line each ---------------------------------------------
def read_one(path: str) -> tuple[str, str]:
    """(outcome, detail) of opening ``path`` and reading every checked field."""
    import pipeline.snapshot as snapshot
    from pipeline.errors import InputError
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            snap = snapshot.open(path, chunk=path.endswith(".hdf5") and ".0." not in path)
            for t, n in enumerate(snap.counts):
                if not n:
                    continue
                fields = snap.fields(t)
                for name in CHECKED:
                    if name not in fields or (t != 0 and name in ("SmoothingLength", "Density")):
                        continue   # collisionless h is the same code path as gas h; keep tries short
                    arr = snap.read(t, name)
                    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                        return "nonfinite", f"PartType{t}/{name}"
                    if name in ("SmoothingLength", "Temperature") and arr.size and not (arr > 0).all() \
                            and not (name == "Temperature" and (arr >= 0).all()):
                        return "nonfinite", f"PartType{t}/{name} out of range"
            for key in ("Time", "Redshift", "BoxSize"):
                if not np.isfinite(snap.header[key]):
                    return "nonfinite", f"header {key}"
        return "ok", ""
    except InputError as err:
        return "InputError", str(err)[:200]
    except Exception as err:   # noqa: BLE001 - the defect this suite looks for
        return "escaped", f"{type(err).__name__}: {err}"[:300]


def worker(listing: str) -> None:
    for i, path in enumerate(Path(listing).read_text().splitlines()):
        print(json.dumps({"start": i}), flush=True)
        t0 = time.perf_counter()
        outcome, detail = read_one(path)
        print(json.dumps({"i": i, "outcome": outcome, "detail": detail,
                          "seconds": round(time.perf_counter() - t0, 4)}), flush=True)


# -- base files ------------------------------------------------------------------------------
def _synthetic(tmp, fmt, **kw):
    from pipeline.synthetic import universe
    needs = {0: ["SmoothingLength", "InternalEnergy", "Density"], 1: [], 4: []}
    return universe(tmp, needs, n=4, snapshots=1, format=fmt, workers=1, **kw)[0]


def base_files(tmp: Path, shared: Path | None) -> dict[str, list[Path]]:
    """category -> base files (a multi-file snapshot lists its member files)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from test_snapshot_codes import write_arepo_chunks, write_swift
    import h5py
    out = {}
    for fmt, bo in (("gadget1", "<"), ("gadget1", ">"), ("gadget2", "<"), ("gadget2", ">")):
        path = _synthetic(tmp / f"{fmt}{bo}", fmt, byteorder=bo)
        out[f"{fmt}-{'le' if bo == '<' else 'be'}"] = [Path(path)]
    out["gadget4-hdf5"] = [Path(_synthetic(tmp / "g4", "hdf5", hdf5_layout="gadget4"))]
    out["swift"] = [write_swift(tmp / "swift.hdf5", n=200, kernel="Wendland C2")[0]]
    write_arepo_chunks(tmp / "snapdir_099", nfiles=2, n=60)
    out["arepo-tng"] = sorted((tmp / "snapdir_099").glob("*.hdf5"))
    gizmo = tmp / "gizmo.hdf5"
    rng = np.random.default_rng(1)
    with h5py.File(gizmo, "w") as f:
        hd = f.create_group("Header").attrs
        hd["NumPart_ThisFile"] = hd["NumPart_Total"] = np.array([60, 0, 0, 0, 0, 0], "u4")
        hd["NumPart_Total_HighWord"] = np.zeros(6, "u4")
        hd["MassTable"], hd["Time"], hd["Redshift"], hd["BoxSize"] = np.zeros(6), 1.0, 0.0, 5.0
        hd["GIZMO_version"], hd["HubbleParam"] = 2022, 0.7
        g = f.create_group("PartType0")
        g["Coordinates"], g["Masses"] = rng.random((60, 3)) * 5, np.ones(60, np.float32)
        g["SmoothingLength"], g["Density"] = rng.uniform(0.5, 1, 60), np.ones(60)
        g["InternalEnergy"], g["Metallicity"] = np.full(60, 10.0), np.full((60, 11), 0.02)
    out["gizmo"] = [gizmo]
    if shared is not None:
        for name in ("gassphere_littleendian.dat", "gadget2_format2_gas.dat", "swift_mw_galaxy.hdf5",
                     "arepo_auriga_cosmo.hdf5"):
            shutil.copy(shared / name, tmp / name)
            out[f"real:{name}"] = [tmp / name]
    return out


# -- mutations ---------------------------------------------------------------------------------
def _gadget_boundaries(path: Path) -> list[int]:
    from pipeline.snapshot.gadget import GadgetFile
    try:
        g = GadgetFile(path)
        return [g.data_start] + [e.offset + e.length + 4 for e in g.index().values()]
    except Exception:   # noqa: BLE001
        return [0]


def mutate_bytes(rng, raw: bytes, kind: str, boundaries, gadget: bool) -> bytes:
    raw = bytearray(raw)
    if kind == "flip":
        for _ in range(int(rng.integers(1, 9))):
            raw[int(rng.integers(len(raw)))] ^= 1 << int(rng.integers(8))
    elif kind == "truncate-boundary":
        raw = raw[:int(rng.choice(boundaries))]
    elif kind == "truncate-between":
        raw = raw[:int(rng.integers(1, len(raw)))]
    elif kind == "marker" and gadget:   # a record marker (or header word) set to a random value
        at = int(rng.choice(boundaries)) if rng.random() < 0.7 else int(rng.integers(0, 264)) & ~3
        at = min(at, len(raw) - 4)
        raw[at:at + 4] = int(rng.choice([0, 1, 8, 255, 256, 2 ** 31 - 1, 2 ** 32 - 1, int(rng.integers(2 ** 32))])
                             ).to_bytes(4, "little")
    elif kind == "header" and gadget:   # a float64 or int32 of the 256-byte header
        off = 4 + (16 if raw[:4] == b"\x08\x00\x00\x00" or raw[:4] == b"\x00\x00\x00\x08" else 0)
        field = int(rng.integers(0, 256 - 8)) & ~3
        value = rng.choice(BAD_VALUES)
        raw[off + field:off + field + 8] = np.float64(value).tobytes() if rng.random() < 0.5 else \
            np.int32(rng.choice([-1, 0, 2 ** 31 - 1, 7])).tobytes() * 2
    return bytes(raw)


def mutate_hdf5(rng, path: Path, kind: str) -> None:
    import h5py
    with h5py.File(path, "r+") as f:
        groups = [k for k in f if isinstance(f[k], h5py.Group)]
        datasets = [f"{g}/{d}" for g in groups if g.startswith("PartType") for d in f[g]]
        attrs = [(g, a) for g in groups for a in f[g].attrs]
        if kind == "attr" and attrs:
            g, a = attrs[int(rng.integers(len(attrs)))]
            choice = int(rng.integers(7))
            if choice == 0:
                del f[g].attrs[a]
            else:
                f[g].attrs[a] = [b"text", np.zeros((2, 3)), np.array([]), np.full(7, np.nan),
                                 np.array([1e308, -1e308]), np.array([2 ** 62], "i8")][choice - 1]
        elif kind == "value" and datasets:
            d = datasets[int(rng.integers(len(datasets)))]
            data = f[d][...]
            if data.size and data.dtype.kind == "f":
                data.reshape(-1)[int(rng.integers(data.size))] = rng.choice(BAD_VALUES)
                f[d][...] = data
        elif kind == "dataset" and datasets:
            d = datasets[int(rng.integers(len(datasets)))]
            choice = int(rng.integers(4))
            if choice == 0:
                del f[d]
            elif choice == 1:
                f.move(d, d + "_renamed")
            elif choice == 2:
                shape = f[d].shape
                del f[d]
                f[d] = np.zeros((max(shape[0] - 1, 0),) + shape[1:])
            else:
                del f[d]
                f[d] = np.array([b"x"] * 3)
        elif kind == "group" and groups:
            g = groups[int(rng.integers(len(groups)))]
            if rng.random() < 0.5:
                del f[g]
            else:
                del f[g]
                f[g] = np.zeros(3)   # a dataset where a group belongs


GADGET_KINDS = ("flip", "truncate-boundary", "truncate-between", "marker", "header", "value")
HDF5_KINDS = ("flip", "truncate-between", "attr", "value", "dataset", "group")


def make_mutants(tmp: Path, bases: dict, tries: int, rng) -> list[tuple[str, str, Path]]:
    """(category, mutation, path to open) for ``tries`` mutants per category."""
    out = []
    for category, files in bases.items():
        hdf5 = files[0].suffix == ".hdf5"
        for k in range(tries):
            kind = (HDF5_KINDS if hdf5 else GADGET_KINDS)[k % len(HDF5_KINDS if hdf5 else GADGET_KINDS)]
            folder = tmp / "m" / f"{category.replace(':', '_')}-{k}"
            folder.mkdir(parents=True)
            copies = [Path(shutil.copy(f, folder / f.name)) for f in files]
            victim = copies[int(rng.integers(len(copies)))]
            if hdf5 and kind in ("attr", "value", "dataset", "group"):
                mutate_hdf5(rng, victim, kind)
            elif not hdf5 and kind == "value":   # a float of a data block: NaN, inf, negative...
                bounds = _gadget_boundaries(victim)
                raw = bytearray(victim.read_bytes())
                at = int(rng.integers(bounds[0] + 4, len(raw) - 8)) & ~3
                big = raw[:4] in (b"\x00\x00\x01\x00", b"\x00\x00\x00\x08")
                raw[at:at + 4] = np.array([rng.choice(BAD_VALUES)], ">f4" if big else "<f4").tobytes()
                victim.write_bytes(bytes(raw))
            else:
                raw = victim.read_bytes()
                victim.write_bytes(mutate_bytes(rng, raw, kind, _gadget_boundaries(victim) if not hdf5 else [0],
                                                not hdf5))
            out.append((category, kind, copies[0]))
    return out


def run_worker(mutants, listing: Path):
    listing.write_text("\n".join(str(p) for _, _, p in mutants))
    proc = subprocess.Popen([sys.executable, __file__, str(listing)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=Path(__file__).parent.parent,
                            env=dict(os.environ, PYTHONPATH=str(Path(__file__).parent.parent)))
    results, started = {}, None
    try:
        while True:
            ready, _, _ = select.select([proc.stdout], [], [], BOUND_S)
            if not ready:
                return results, ("hang", started)
            line = proc.stdout.readline()
            if not line:
                break
            msg = json.loads(line)
            if "start" in msg:
                started = msg["start"]
            else:
                results[msg["i"]] = msg
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    if proc.returncode != 0:
        return results, (f"crash (exit {proc.returncode}): {proc.stderr.read()[-500:]}", started)
    return results, None


def test_readers_survive_mutants(tmp_path, request):
    from conftest import SHARED_DATA, fuzz_tries
    shared = SHARED_DATA if (SHARED_DATA / "README.md").exists() else None
    rng = np.random.default_rng(SEED)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bases = base_files(tmp_path, shared)
    tries = fuzz_tries(12)
    mutants = make_mutants(tmp_path, bases, tries, rng)
    t0 = time.perf_counter()
    results, failure = run_worker(mutants, tmp_path / "listing.txt")
    elapsed = time.perf_counter() - t0
    figures, by_kind = {}, {}
    for i, (category, kind, _) in enumerate(mutants):
        outcome = results.get(i, {}).get("outcome", "not run")
        figures.setdefault(category, Counter())[outcome] += 1
        by_kind.setdefault(kind, Counter())[outcome] += 1
    slowest = max(results.values(), key=lambda r: r["seconds"], default={"seconds": 0, "i": 0})
    report = {"seed": SEED, "tries": len(mutants), "seconds": round(elapsed, 1),
              "slowest_read_s": slowest["seconds"],
              "slowest": list(mutants[slowest.get("i", 0)][:2]) if results else None,
              "categories": {c: dict(v) for c, v in figures.items()},
              "mutations": {k: dict(v) for k, v in by_kind.items()}}
    print(json.dumps(report, indent=1))
    if os.environ.get("GAEPSI_FUZZ_REPORT"):
        Path(os.environ["GAEPSI_FUZZ_REPORT"]).write_text(json.dumps(report, indent=1) + "\n")
    if failure is not None:
        what, i = failure
        category, kind, path = mutants[i]
        pytest.fail(f"{what} reading mutant {i} ({category}, {kind}): {path}")
    bad = [(mutants[i][:2], r["outcome"], r["detail"]) for i, r in results.items()
           if r["outcome"] not in ("ok", "InputError")]
    assert not bad, bad[:10]
    assert len(results) == len(mutants)
    assert slowest["seconds"] < BOUND_S
    # every category met both outcomes at scale 1 or more: the mutations reach the checks
    assert all(v["InputError"] > 0 for v in figures.values()), figures


if __name__ == "__main__":
    worker(sys.argv[1])
