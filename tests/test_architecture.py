"""The house rules of docs/architecture.md, checked on the code itself: pipeline/'s modules import
only modules of their own layer or of a layer below (``LAYERS``, bottom first; every import counts,
a function's deferred ones too), no circle of imports runs through pipeline/, and no circle through
the C core's units (core/*.c and the headers they include)."""
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"

# The layers of pipeline/, bottom first: a module may import its own layer's modules and those of
# any layer below, never one above (``name.*``: a package's modules). docs/architecture.md draws it.
LAYERS = [
    ("leaves", ["errors", "constants", "atomic", "progress", "budget", "demo"]),
    ("core binding", ["_core", "colortable", "configcheck"]),
    ("pixels", ["kernel", "quantize"]),
    ("formats", ["formats", "formats.*"]),
    ("snapshot", ["snapshot", "snapshot.*"]),
    ("synthetic", ["synthetic", "synthetic.*"]),
    ("scene", ["scene"]),
    ("interpolate", ["interpolate"]),
    ("remap", ["remap"]),
    ("view", ["view"]),
    ("center", ["center"]),          # center: auto (shrinking spheres, the potential minimum)
    ("geometry", ["geometry"]),
    ("raster", ["raster"]),
    ("limits", ["limits"]),
    ("colormap", ["colormap"]),
    ("composite", ["composite"]),
    ("pyramid", ["pyramid"]),
    ("video", ["video"]),
    ("timemachine", ["timemachine"]),
    ("serve", ["serve"]),
    ("frame", ["frame"]),
    ("project", ["project"]),        # pipeline.project: one field's map with units (the face's)
    ("render", ["render"]),
    ("huge", ["huge", "huge.*"]),
    ("plan", ["plan"]),
    ("repair", ["repair"]),          # the workflow's start and `pipeline verify`: what is damaged
    ("stages", ["stages", "stages.*"]),
    ("jobserver", ["jobserver"]),
    ("lock", ["lock"]),              # one run per output folder; sweeps the job servers' leftovers
    ("process", ["runtime", "cli", "__main__"]),
    ("face", [""]),                    # pipeline/__init__.py: the Python face
]


def modules() -> dict:
    """Dotted name below pipeline ("" for the package itself) -> file."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known) -> set:
    """The pipeline modules that module ``name`` imports, anywhere in its text."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name[len("pipeline."):] if a.name != "pipeline" else ""
                       for a in node.names if a.name.split(".")[0] == "pipeline"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
            elif (node.module or "").split(".")[0] == "pipeline":
                base = []
            else:
                continue
            module = [p for p in (node.module or "").split(".") if p]
            if not node.level:
                module = module[1:]                       # drop "pipeline"
            prefix = base + module
            targets = [".".join(prefix + [a.name]) if ".".join(prefix + [a.name]) in known
                       else ".".join(prefix) for a in node.names]
        else:
            continue
        for target in targets:
            while target not in known and target:
                target = target.rpartition(".")[0]
            if target != name and target in known:
                found.add(target)
    return found


def layer_of(name: str) -> int:
    for rank, (_, members) in enumerate(LAYERS):
        for member in members:
            if member == name or (member.endswith(".*") and name.startswith(member[:-1])):
                return rank
    raise KeyError(name)


def graph() -> dict:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def circles(edges: dict) -> list:
    """The strongly connected components of more than one node (or a node on its own loop)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    missing = [name or "pipeline/__init__.py" for name in modules()
               if not _placed(name)]
    assert not missing, f"place these modules in LAYERS (and docs/architecture.md): {missing}"


def _placed(name: str) -> bool:
    try:
        layer_of(name)
    except KeyError:
        return False
    return True


def test_no_module_imports_upward():
    upward = [f"pipeline.{a or '__init__'} ({LAYERS[layer_of(a)][0]}) imports pipeline.{b} "
              f"({LAYERS[layer_of(b)][0]})"
              for a, targets in graph().items() if _placed(a)
              for b in sorted(targets) if _placed(b) and layer_of(b) > layer_of(a)]
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_no_circle_of_imports():
    found = circles(graph())
    assert not found, f"import circles in pipeline/: {found}"


def test_the_checks_see_an_upward_import_and_a_circle():
    """The checks themselves: a made-up upward edge and a circle are found."""
    edges = graph()
    assert "raster" in edges["frame"]                       # frame really imports raster ...
    assert layer_of("raster") < layer_of("frame")           # ... downward
    assert circles({**edges, "raster": edges["raster"] | {"frame"}}) == [["frame", "raster"]]
    assert circles(edges) == []


def core_units() -> dict:
    """core/: unit (a .c file's stem) -> the other units whose headers its .c file includes, and
    header -> the headers it includes (``#include "x.h"``)."""
    include = re.compile(r'^\s*#\s*include\s+"([^"]+)\.h"', re.M)
    core = ROOT / "core"
    units = {p.stem: {h for h in include.findall(p.read_text()) if h != p.stem}
             for p in core.glob("*.c")}
    headers = {p.stem + ".h": {h + ".h" for h in include.findall(p.read_text())}
               for p in core.glob("*.h")}
    return {"units": units, "headers": headers}


def test_no_circle_through_the_c_core():
    core = core_units()
    assert core["units"]["raster"] >= {"raster_tiles", "kernel"}    # the parse sees includes
    assert not circles(core["units"]), "core/*.c include each other's headers in a circle"
    assert not circles(core["headers"]), "core/*.h include each other in a circle"
