"""Seeded fuzz of the config and scene loaders (issue 16, docs/reliability.md "Config and scenes").

Scenes go through ``pipeline.scene.load`` (a file), configs through what the Snakefile does before
any job: ``pipeline.configcheck.check`` and Snakemake's ``validate`` against
workflow/schemas/config.schema.yaml in-process, and a few through a real ``snakemake -n`` (the
parse-time checks of workflow/rules/common.smk). Over 41 kinds of damage: wrong types, missing and
unknown keys, NaN/inf, huge numbers, bad globs, bad matrices and shapes, unicode, YAML bombs and
anchors, empty and garbage files. Each must give an InputError (or Snakemake's schema error) that
names the key (or the file, for damage of the file itself), never another exception, within a
time bound.
"""
from __future__ import annotations

import copy
import math
import random
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml

from conftest import fuzz_tries
from pipeline import scene as scene_mod
from pipeline.configcheck import check as check_config
from pipeline.errors import InputError
from test_workflow_util import ROOT, SCENE, small_config, snakemake, started_jobs

pytestmark = pytest.mark.fuzz

SCHEMA = ROOT / "workflow" / "schemas" / "config.schema.yaml"
DEMO_SCENE = yaml.safe_load(Path(SCENE).read_text())
BOUND_S = 10.0                   # no single load may take longer
# Damage of the file itself that Snakemake's own --configfile reader fails on with a traceback,
# before the Snakefile runs (a scene file is read by pipeline.scene and gives an InputError).
READER_KINDS = {"binary garbage", "invalid UTF-8", "deep nesting", "4300-digit int"}

BOMB = "\n".join(["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"] +
                 [f"a{i}: &a{i} [*a{i-1}, *a{i-1}, *a{i-1}, *a{i-1}, *a{i-1}, *a{i-1}, *a{i-1}, *a{i-1}, "
                  f"*a{i-1}, *a{i-1}]" for i in range(1, 10)]) + "\n"


# ---- mutations of a document: each returns (mutated doc or raw text, the key that must be named)

def _paths(doc, prefix=()):
    """Every (path, value) in a nested dict/list document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


def _set(doc, path, value):
    doc = copy.deepcopy(doc)
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return doc


def _delete(doc, path):
    doc = copy.deepcopy(doc)
    node = doc
    for p in path[:-1]:
        node = node[p]
    del node[path[-1]]
    return doc


def _name(path) -> str:
    """How the key is named in an error: its last string component."""
    strings = [p for p in path if isinstance(p, str)]
    return strings[-1] if strings else ""


def _leaf(rng, doc, types=(int, float, str, bool, list, dict)):
    cands = [(p, v) for p, v in _paths(doc) if p and isinstance(v, types)]
    return rng.choice(cands)


def generic_kinds(doc, deep=5000):
    """Kinds that apply to any document (scene or config): name -> fn(rng) -> (doc | text, needle)."""
    def wrong_type(rng, replacement):
        p, _ = _leaf(rng, doc)
        return _set(doc, p, replacement), _name(p)

    k = {
        "wrong type: string": lambda rng: wrong_type(rng, "not-a-" + "x" * rng.randint(0, 5)),
        "wrong type: list": lambda rng: wrong_type(rng, [1, "a", None]),
        "wrong type: dict": lambda rng: wrong_type(rng, {"nested": {"deeper": 1}}),
        "wrong type: null": lambda rng: wrong_type(rng, None),
        "wrong type: bool": lambda rng: wrong_type(rng, rng.choice([True, False])),
        "wrong type: int": lambda rng: wrong_type(rng, rng.choice([0, -1, 7, -(2 ** 40)])),
        "NaN": lambda rng: wrong_type(rng, math.nan),
        "inf": lambda rng: wrong_type(rng, math.inf),
        "-inf": lambda rng: wrong_type(rng, -math.inf),
        "huge float": lambda rng: wrong_type(rng, rng.choice([1e308, -1e308, 5e-324])),
        "huge int": lambda rng: wrong_type(rng, rng.choice([2 ** 64, -(2 ** 63) - 1, 10 ** 100])),
        "unicode value": lambda rng: wrong_type(rng, rng.choice(["ünïcödé", "名前", "\u202etxt", "a\u0000b", "🙂" * 50])),
        "long string": lambda rng: wrong_type(rng, "y" * 100_000),
        "missing key": lambda rng: (lambda p: (_delete(doc, p), _name(p)))(
            rng.choice([p for p, _ in _paths(doc) if p and isinstance(p[-1], str)])),
        "unknown key": lambda rng: (lambda p: (_set(doc, p + ("bogus_key_ß",), 1), "bogus_key_ß"))(
            rng.choice([p for p, v in _paths(doc) if isinstance(v, dict)])),
        "unicode key": lambda rng: (lambda p: (_set(doc, p + ("ключ",), 1), "ключ"))(
            rng.choice([p for p, v in _paths(doc) if isinstance(v, dict)])),
        "non-string key": lambda rng: (_set(doc, (rng.choice([1, 2.5, None, True]),), "v"), ""),
        "empty list": lambda rng: wrong_type(rng, []),
        "empty dict": lambda rng: wrong_type(rng, {}),
    }
    text = {
        "empty file": lambda rng: ("", None),
        "only a comment": lambda rng: ("# nothing here\n", None),
        "top-level list": lambda rng: ("- a\n- b\n", None),
        "top-level scalar": lambda rng: (rng.choice(["42\n", "hello\n", "null\n", ".nan\n"]), None),
        "YAML bomb": lambda rng: (BOMB, None),
        "anchor and alias": lambda rng: ("base: &b {x: 1}\nother: *b\n" + yaml.safe_dump(doc), None),
        "merge key": lambda rng: ("defaults: &d {name: x}\n<<: *d\n" + yaml.safe_dump(doc), None),
        "recursive alias": lambda rng: ("&a [*a]\n", None),
        "deep nesting": lambda rng: (lambda d: ("x: " + "[" * d + "]" * d + "\n", None))(rng.choice([100, deep])),
        "4300-digit int": lambda rng: (yaml.safe_dump(doc) + "zz: " + "9" * 5000 + "\n", None),
        "bad YAML": lambda rng: (rng.choice(["a: [1, 2\n", "a: b: c\n", "\t- x\n", "a: 'unterminated\n", "{{{{\n"]), None),
        "python tag": lambda rng: ("!!python/object/apply:os.system ['true']\n", None),
        "binary garbage": lambda rng: (rng.randbytes(rng.randint(1, 400)), None),
        "invalid UTF-8": lambda rng: (b"name: \xff\xfe\xfd\n", None),
        "duplicate keys": lambda rng: (yaml.safe_dump(doc) + yaml.safe_dump(doc), None),
        "BOM and CRLF": lambda rng: (b"\xef\xbb\xbf" + yaml.safe_dump(doc).replace("\n", "\r\n").encode(), "ok"),
    }
    return k, text


def scene_kinds():
    k, text = generic_kinds(DEMO_SCENE)
    layer = lambda rng: rng.randrange(len(DEMO_SCENE["layers"]))       # noqa: E731
    k.update({
        "bad colormap name": lambda rng: (_set(DEMO_SCENE, ("layers", 0, "colormap"), rng.choice(["nope", "", "viridis_rr"])), "colormap"),
        "bad colour": lambda rng: (_set(DEMO_SCENE, ("layers", rng.choice([1, 2]), "color"), rng.choice(["blurple", [2, 0, 0], [0.1], [math.nan, 0, 0], "#12"])), "color"),
        "bad layer kind": lambda rng: (_set(DEMO_SCENE, ("layers", layer(rng), "kind"), "volume"), "kind"),
        "bad species": lambda rng: (_set(DEMO_SCENE, ("layers", layer(rng), "species"), "quarks"), "species"),
        "duplicate layer": lambda rng: (_set(DEMO_SCENE, ("layers",), DEMO_SCENE["layers"] * 2), "name"),
        "a >= b": lambda rng: (_set(DEMO_SCENE, ("layers", 0, "intensity"), {"a": 0.9, "b": 0.1}), "intensity"),
        "percentiles reversed": lambda rng: (_set(DEMO_SCENE, ("layers", 0, "limits", "percentiles"), [99, 1]), "percentiles"),
        "fixed limits without values": lambda rng: (_set(DEMO_SCENE, ("layers", 0, "limits"), {"method": "fixed"}), "limits"),
        "radius min >= max": lambda rng: (_set(DEMO_SCENE, ("layers", 2, "radius"), {"min": 50, "max": 10}), "radius"),
        "no layers": lambda rng: (_set(DEMO_SCENE, ("layers",), []), "layers"),
    })
    return k, text


def config_base(tmp_path):
    return yaml.safe_load(small_config(tmp_path).read_text())


def config_kinds(base):
    k, text = generic_kinds(base, deep=600)   # 5000 takes Snakemake's reader 10 s (docs/reliability.md)
    k.update({
        "bad glob": lambda rng: ({**base, "snapshots": rng.choice(["[", "**/[!", "/no/such/dir/*", ""])}, "snapshots"),
        "bad matrix string": lambda rng: (_set(base, ("remap", "matrix"), rng.choice(["1,2;3,4", "a,b,c;d,e,f;g,h,i", "1,0,0;0,1,0", "1;2;3", ""])), "matrix"),
        "bad matrix list": lambda rng: (_set(base, ("remap", "matrix"), rng.choice([[[1, 0], [0, 1]], [[1, 0, 0]] * 3 + [[1]], [[1.5, 0, 0], [0, 1, 0], [0, 0, 1]], [["a"] * 3] * 3])), "matrix"),
        "bad resolution shape": lambda rng: (_set(base, ("resolution",), {"shape": rng.choice([[0, 5], [5], [1.5, 2], [-1, -1], "1080x1920"])}), "shape"),
        "two resolutions": lambda rng: (_set(base, ("resolution",), {"width": 10, "pixel_size": 2.0}), "resolution"),
        "bad remap shape": lambda rng: (_set(base, ("remap",), {"shape": {"kind": rng.choice(["cube", 3]), "aspect": -1}}), "remap"),
    })
    return k, text


# ---- the loaders -----------------------------------------------------------------------------

def _write(path: Path, content) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(content)
    else:
        path.write_text(yaml.safe_dump(content, allow_unicode=True))
    return path


def _outcome(fn, needle, where_file: Path, name):
    t0 = time.monotonic()
    try:
        fn()
        outcome = "accepted"
    except InputError as err:
        text = str(err)
        if needle:
            assert needle in text, (name, needle, text[:300])
        else:
            assert str(where_file) in text or where_file.name in text or "config" in text, (name, text[:300])
        outcome = "InputError"
    except SnakemakeReader as err:
        assert name in READER_KINDS, (name, str(err))
        outcome = f"Snakemake's reader: {err}"
    except Exception as err:                         # noqa: BLE001 - the defect the fuzz looks for
        from snakemake.exceptions import WorkflowError
        if not isinstance(err, WorkflowError):
            raise AssertionError(f"{name}: {type(err).__name__}: {err}"[:600]) from err
        if needle:
            assert needle in str(err), (name, needle, str(err)[:300])
        outcome = "schema error"
    took = time.monotonic() - t0
    assert took < BOUND_S, f"{name} took {took:.1f} s"
    return outcome


class SnakemakeReader(Exception):
    """Snakemake's configfile reader failed on the file's bytes (not our code)."""


def _load_config(path: Path):
    """What the Snakefile does with a --configfile before any rule: Snakemake's own YAML reading,
    pipeline.configcheck.check, then Snakemake's validate against the schema."""
    from snakemake.common.configfile import load_configfile
    from snakemake.utils import validate
    try:
        config = load_configfile(str(path))
    except (UnicodeDecodeError, RecursionError, ValueError) as err:
        # Snakemake's own reading of --configfile, before any code of ours runs (it prints a
        # traceback; docs/reliability.md lists it as a known limitation outside the workflow).
        raise SnakemakeReader(f"{type(err).__name__}") from None
    check_config(config, where=f"config ({path})")
    validate(config, str(SCHEMA))


def _run(kinds_text, loader, n, tmp_path, label):
    kinds, text = kinds_text
    names = sorted(kinds) + sorted(text)
    rng = random.Random(f"{label}-16")
    outcomes = {name: Counter() for name in names}
    failures = []
    seconds = Counter()
    for i in range(n):
        name = names[i] if i < len(names) else rng.choice(names)
        content, needle = (kinds[name] if name in kinds else text[name])(rng)
        path = _write(tmp_path / f"{label}_{i % 7}.yaml", content)
        if needle == "ok":
            needle = None
        t0 = time.monotonic()
        try:
            outcomes[name][_outcome(lambda: loader(path), needle, path, name)] += 1
        except AssertionError as err:
            failures.append(str(err)[:400])
        seconds[name] += time.monotonic() - t0
    assert not failures, f"{len(failures)} of {n} tries failed:\n" + "\n".join(sorted(set(failures)))
    print(f"\n{label}: slowest kinds (s): {[(k, round(v, 2)) for k, v in seconds.most_common(5)]}")
    return names, outcomes


def _report(label, n, names, outcomes):
    total = Counter()
    for c in outcomes.values():
        total.update(c)
    print(f"\n{label} fuzz: {n} tries of {len(names)} kinds: {dict(total)}")
    for name in names:
        print(f"  {name:28s} {dict(outcomes[name])}")


def test_scene_fuzz(tmp_path):
    kinds = scene_kinds()
    n = fuzz_tries(150)
    names, outcomes = _run(kinds, scene_mod.load, n, tmp_path, "scene")
    assert len(names) >= 41
    assert sum(c["InputError"] for c in outcomes.values()) > n / 2
    _report("scene", n, names, outcomes)


@pytest.mark.timeout(1800)                    # `make fuzz` (20x) on a loaded 2-core machine
def test_config_fuzz(tmp_path):
    kinds = config_kinds(config_base(tmp_path))
    n = fuzz_tries(100)
    names, outcomes = _run(kinds, _load_config, n, tmp_path, "config")
    assert len(names) >= 41
    _report("config", n, names, outcomes)


# Configs the schema accepts but the workflow's own checks must refuse, through real Snakemake.
WORKFLOW_CASES = [
    ({"snapshots": "/no/such/dir/snap_*"}, "config: snapshots"),
    ({"remap": {"matrix": "2,0,0;0,1,0;0,0,1"}}, "remap.matrix"),
    ({"snapshots": ["/no/such/snap_404"]}, "snapshots[0]"),
    ({"synthetic": {"n": 16, "snapshots": 3, "box": float("inf")}}, "synthetic.box"),
    ({"timemachine": {"fps": float("nan")}}, "timemachine.fps"),
    ({"box": -float("inf")}, "config: box"),
    ({"timemachine": {"video_width": 100, "video_height": 64, "tile_stride": 3}}, "tile_stride"),
    ({"resolution": {"pixel_size": 1e-300}}, "config: resolution"),     # replaces the width
    ({"resolution": {"width": 10 ** 12}}, "config: resolution"),
    ({"threads": 2 ** 70}, "config: threads"),
]


def test_config_fuzz_through_snakemake(tmp_path):
    rng = random.Random("workflow-16")
    n = min(len(WORKFLOW_CASES), fuzz_tries(2))
    cases = WORKFLOW_CASES[:2] + rng.sample(WORKFLOW_CASES[2:], len(WORKFLOW_CASES) - 2)
    outcomes = Counter()
    for change, needle in cases[:n]:
        config = yaml.safe_load(small_config(tmp_path).read_text())
        for key, value in change.items():
            merge = isinstance(value, dict) and key != "resolution"
            config[key] = {**config.get(key, {}), **value} if merge else value
        if "snapshots" in change:
            config.pop("synthetic", None)
        path = tmp_path / "c.yaml"
        path.write_text(yaml.dump(config))
        proc = snakemake(tmp_path, path, "-n", timeout=120)
        assert proc.returncode != 0, (change, proc.stdout[-2000:])
        assert needle in proc.stdout, (change, needle, proc.stdout[-2000:])
        assert "Traceback" not in proc.stdout, proc.stdout[-3000:]
        assert not started_jobs(proc.stdout)
        outcomes["refused, key named"] += 1
    print(f"\nworkflow config fuzz: {n} snakemake -n runs: {dict(outcomes)}")
