"""Gaepsi pipeline: cosmological SPH snapshots -> terapixel stills and gigapixel Time Machines.

From Python (docs/python.md)::

    import pipeline
    snap = pipeline.open("output/snap_007")                      # pipeline.snapshot.open
    p = pipeline.project(snap, field="density", shape=(512, 512))   # a map with units
    rgb, maps = pipeline.render("output/snap_007", scene="massiveblack", shape=(1080, 1920))

Stages, in data-flow order (each one a module here, a rule file in workflow/rules/ and, where it
computes per pixel or per particle, a C unit in core/):

    snapshot -> remap -> raster -> colormap -> composite -> pyramid -> video -> timemachine

Conventions used everywhere are in docs/conventions.md. The names above are imported on first
use (``__getattr__``), so ``import pipeline`` (and the ``pipeline`` command's start) stays cheap:
no numpy until a name needs it.
"""
__version__ = "0.1.0"

# name -> (module, attribute or None for the module itself)
_FACE = {
    "open": ("pipeline.snapshot", "open"),
    "snapshot": ("pipeline.snapshot", None),
    "project": ("pipeline.project", None),      # a callable module: pipeline.project(...)
    "render": ("pipeline.render", None),        # a callable module: pipeline.render(...)
    "Region": ("pipeline.view", "Region"),
    "find_center": ("pipeline.center", "find_center"),
}

__all__ = sorted(_FACE)


def __getattr__(name):
    if name not in _FACE:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    import importlib
    module, attr = _FACE[name]
    value = importlib.import_module(module)
    if attr is not None:
        value = getattr(value, attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_FACE))
