"""HDF5 snapshots: GADGET-2/3, GADGET-4, SWIFT, AREPO/IllustrisTNG and GIZMO layouts (h5py).

Every layout keeps the header as attributes of ``/Header`` and the particles as datasets
``/PartType<N>/<Name>`` (a type with no particles may have no group). They differ in:

- counts: GADGET-2/3 6-long uint32 ``NumPart_*`` + ``NumPart_Total_HighWord``; GADGET-4
  NTYPES-long uint64 without HighWord; SWIFT 7 types (6: neutrinos), 7-entry ``MassTable``;
- cosmology: ``/Header`` (GADGET-2/3, AREPO, GIZMO), ``/Parameters`` (GADGET-4), SWIFT's
  ``/Cosmology`` group (``Omega_m``, ``Omega_lambda``, ``h``, ``Cosmological run``);
- units: ``UnitLength_in_cm`` & co. (GADGET-4, AREPO, GIZMO, in ``/Header`` or
  ``/Parameters``), SWIFT's ``/Units`` group and per-dataset unit attributes;
- names (SWIFT's plurals, AREPO's ``GFM_*``), the meaning of ``SmoothingLength`` and the kernel.

``pipeline.snapshot.codes`` holds those differences; this module reads them. The header of
every code becomes one dict in the GADGET-2/3 key vocabulary (docs/formats.md). Anything a file
holds that does not fit (an attribute of the wrong type or shape, a dataset where a group
belongs, an unreadable object header) is an ``InputError`` naming the file and the object.
"""
from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from . import codes
from .cosmology import Cosmology
from .blocks import NTYPES, lookup

SIGNATURE = b"\x89HDF\r\n\x1a\n"   # a file's first 8 bytes (formats.py detects by it)
_COSMOLOGY = ("Omega0", "OmegaLambda", "HubbleParam")
# header key -> the names codes write it under (GADGET-2/3/4 and AREPO: Omega0 & co.; GIZMO io.c
# write_header_attributes_in_hdf5: Omega_Matter, Omega_Lambda, Omega_Baryon, Omega_Radiation;
# SWIFT's /Cosmology: Omega_m, Omega_lambda, h, ...)
_COSMOLOGY_NAMES = {"Omega0": ("Omega0", "Omega_Matter", "Omega_m"),
                    "OmegaLambda": ("OmegaLambda", "Omega_Lambda", "Omega_lambda"),
                    "HubbleParam": ("HubbleParam", "h"),
                    "OmegaBaryon": ("OmegaBaryon", "Omega_Baryon", "Omega_b"),
                    "OmegaRadiation": ("Omega_Radiation", "Omega_r")}
_UNITS = ("UnitLength_in_cm", "UnitMass_in_g", "UnitVelocity_in_cm_per_s")
# GIZMO spells them UnitLength_In_CGS, UnitMass_In_CGS, UnitVelocity_In_CGS (io.c)
_UNIT_NAMES = {"UnitLength_in_cm": ("UnitLength_in_cm", "UnitLength_In_CGS"),
               "UnitMass_in_g": ("UnitMass_in_g", "UnitMass_In_CGS"),
               "UnitVelocity_in_cm_per_s": ("UnitVelocity_in_cm_per_s", "UnitVelocity_In_CGS")}
_FLAGS = ("Flag_Sfr", "Flag_Feedback", "Flag_Cooling", "Flag_StellarAge", "Flag_Metals",
          "Flag_Entropy_ICs", "Flag_DoublePrecision")
# Root groups read for metadata (attributes only).
_META = ("Code", "Cosmology", "HydroScheme", "Units", "InternalCodeUnits", "Parameters", "Config")
# SWIFT-style unit attributes (the /Units group; pNbody writes them into /Header too).
_SWIFT_UNITS = {"length_cm": "Unit length in cgs (U_L)", "mass_g": "Unit mass in cgs (U_M)",
                "time_s": "Unit time in cgs (U_t)", "velocity_cm_s": "Unit velocity in cgs (U_V)"}
# Per-dataset unit attributes of SWIFT (docs/formats.md, "Units").
_FIELD_UNIT_ATTRS = ("Conversion factor to CGS (not including cosmological corrections)",
                     "Conversion factor to physical CGS (including cosmological corrections)",
                     "U_L exponent", "U_M exponent", "U_t exponent", "U_I exponent", "U_T exponent",
                     "a-scale exponent", "h-scale exponent", "Expression for physical CGS units",
                     "Value stored as physical",
                     # GADGET-4 (src/io/io.cc write_dataset_attributes) and AREPO (src/io/io.c)
                     "a_scaling", "h_scaling", "length_scaling", "mass_scaling", "velocity_scaling", "to_cgs")
MAX_TYPES = 64            # more particle types than any code defines: a damaged header
MAX_FILES = 1 << 20       # NumFilesPerSnapshot beyond this is a damaged header


class _Attrs:
    """Typed, checked access to one HDF5 object's attributes: every value is numeric, finite
    where asked, of the expected length, or an InputError naming file and attribute."""

    def __init__(self, path, where: str, attrs: dict):
        self.path, self.where, self.attrs = path, where, attrs

    def __contains__(self, key):
        return key in self.attrs

    def _fail(self, key, message, value):
        raise InputError(message, where=f"{self.path}: {self.where}/{key}",
                         value=value if np.size(value) < 20 else f"{np.size(value)} values")

    def numbers(self, key, kind="f"):
        """The attribute as a list of numbers. A numeric string counts as its number: SWIFT
        writes every /Parameters value as text (src/parser.c, parser_write_params_to_hdf5:
        ``InitialConditions:periodic`` = b'1')."""
        value = self.attrs[key]
        try:
            arr = np.asarray(value)
            if arr.ndim > 1:
                raise TypeError
            arr = arr.ravel()
            if arr.dtype.kind in "SUO":
                arr = np.array([float(x.decode("ascii") if isinstance(x, bytes) else str(x)) for x in arr])
            if arr.dtype.kind not in "biuf":
                raise TypeError
            if kind == "i" and arr.dtype.kind == "f" and not np.all(arr == np.round(arr)):
                raise ValueError
            out = [float(x) for x in arr] if kind == "f" else [int(x) for x in arr]
        except (TypeError, ValueError, OverflowError, UnicodeError):
            self._fail(key, "expected a number or a 1-d numeric array", value)
        if kind == "f" and not all(math.isfinite(x) for x in out):
            self._fail(key, "must be finite", value)
        return out

    def number(self, key, kind="f"):
        out = self.numbers(key, kind)
        if len(out) != 1:
            self._fail(key, f"expected one value, found {len(out)}", self.attrs[key])
        return out[0]

    def text(self, key) -> str:
        value = self.attrs[key]
        arr = np.asarray(value).ravel()
        if arr.size != 1 or arr.dtype.kind not in "SUO":
            self._fail(key, "expected a string", value)
        item = arr[0]
        return item.decode("utf-8", "replace") if isinstance(item, bytes) else str(item)


class HDF5File:
    """One file of an HDF5 snapshot written by GADGET, SWIFT, AREPO or GIZMO.

    ``header`` (GADGET key vocabulary plus ``Code``, ``Cosmological``, ``Time_source``),
    ``units`` (cgs of the file's length, mass, velocity, time; ``source``), ``kernel`` (a name
    of ``codes.KERNELS``), ``kernel_source``, ``periodic`` (True/False, or None: not recorded).
    Fields are listed and read by pipeline names (``codes.ALIASES``); ``SmoothingLength``
    always comes back as the kernel's support radius."""

    format = "hdf5"

    def __init__(self, path):
        self.path = Path(path)
        self._at = "/"
        try:
            with h5py.File(self.path, "r") as f:
                self._scan(f)
        except InputError:
            raise
        except (OSError, KeyError, ValueError, TypeError, RuntimeError, AttributeError, IndexError,
                OverflowError, UnicodeError, MemoryError) as err:
            raise InputError(f"cannot read HDF5 ({type(err).__name__}: {err})",
                             where=f"{self.path}: {self._at}") from None
        self.counts = self.header["NumPart_ThisFile"]
        for t, sets in self._datasets.items():
            for name, (_, shape, stored) in sets.items():
                if t >= len(self.counts) or not shape or shape[0] != self.counts[t]:
                    raise InputError(f"dataset has {shape[:1]} rows but the header counts "
                                     f"{self.counts[t] if t < len(self.counts) else 0} particles",
                                     where=f"{self.path}: /PartType{t}/{stored}")

    # -- scanning -------------------------------------------------------------------------
    def _group(self, f, name, required=False):
        self._at = f"/{name}"
        if name not in f:
            if required:
                raise InputError(f"HDF5 file has no /{name} group: not a particle snapshot",
                                 where=f"{self.path}: /{name}")
            return None
        obj = f[name]
        if not isinstance(obj, h5py.Group):
            raise InputError("a dataset where a group belongs", where=f"{self.path}: /{name}")
        out = {}
        for key in obj.attrs:
            self._at = f"/{name}/{key}"
            out[key] = obj.attrs[key]
        return out

    def _scan(self, f):
        groups = {name: self._group(f, name) for name in _META}
        groups = {k: v for k, v in groups.items() if v is not None}
        header = _Attrs(self.path, "/Header", self._group(f, "Header", required=True))
        self._datasets, self.field_units = {}, {}
        for key in f:
            self._at = f"/{key}"
            if not key.startswith("PartType"):
                continue
            if not key[8:].isdigit() or int(key[8:]) >= MAX_TYPES:
                raise InputError("particle group name must be PartType<0..63>", where=f"{self.path}: /{key}")
            group = f[key]
            if not isinstance(group, h5py.Group):
                raise InputError("a dataset where a group belongs", where=f"{self.path}: /{key}")
            self._datasets[int(key[8:])] = self._fields(group, key)
        gas = {stored: shape for _, shape, stored in self._datasets.get(0, {}).values()}
        self.code, self.code_evidence = codes.detect(groups, header.attrs, gas)
        self._at = "/Header"
        self.header = self._header(header, groups)
        self.units = self._units(header, groups)
        self.kernel, self.kernel_source, self._h_factor = self._kernel(groups)
        self.periodic, self.periodic_source = self._periodic(groups)

    def _fields(self, group, key) -> dict:
        """pipeline name -> (dtype, shape, stored name) of the numeric datasets of one type."""
        out, t = {}, int(key[8:])
        for name in group:
            self._at = f"/{key}/{name}"
            obj = group[name]
            if not isinstance(obj, h5py.Dataset) or obj.dtype.kind not in "biuf" or obj.ndim not in (1, 2):
                continue   # subgroups, strings, compound types: nothing a stage reads
            canonical = codes.ALIASES.get(name, name)
            if canonical in out and out[canonical][2] == canonical:
                continue   # the file holds both spellings: the pipeline's own name wins
            out[canonical] = (obj.dtype, tuple(int(n) for n in obj.shape), name)
            units = {a: obj.attrs[a] for a in _FIELD_UNIT_ATTRS if a in obj.attrs}
            if units:
                self.field_units[(t, canonical)] = {a: _plain(v) for a, v in units.items()}
        return out

    def _header(self, attrs: _Attrs, groups: dict) -> dict:
        def need(key, kind="f", many=False):
            if key not in attrs:
                raise InputError("missing header attribute", where=f"{self.path}: /Header/{key}")
            return attrs.numbers(key, kind) if many else attrs.number(key, kind)

        params = _Attrs(self.path, "/Parameters", groups.get("Parameters") or {})
        cosmo = _Attrs(self.path, "/Cosmology", groups.get("Cosmology") or {})
        this = need("NumPart_ThisFile", "i", many=True)
        total = need("NumPart_Total", "i", many=True)
        layout = "gadget3" if "NumPart_Total_HighWord" in attrs else "gadget4"
        if layout == "gadget3":
            high = [x & 0xFFFFFFFF for x in attrs.numbers("NumPart_Total_HighWord", "i")]
            high += [0] * (len(total) - len(high))
            total = [(lo & 0xFFFFFFFF) + (hi << 32) for lo, hi in zip(total, high)]
        table = attrs.numbers("MassTable") if "MassTable" in attrs else []
        ntypes = max(NTYPES, len(this), len(total), len(table), max(self._datasets, default=-1) + 1)
        if ntypes > MAX_TYPES or len(this) != len(total):
            raise InputError(f"NumPart_ThisFile has {len(this)} entries, NumPart_Total {len(total)}",
                             where=f"{self.path}: /Header/NumPart_Total")
        for key, values in (("NumPart_ThisFile", this), ("NumPart_Total", total), ("MassTable", table)):
            if any(v < 0 for v in values):
                raise InputError("must not be negative", where=f"{self.path}: /Header/{key}", value=values)
        pad = lambda xs, fill=0: list(xs) + [fill] * (ntypes - len(xs))  # noqa: E731
        swift = self.code == "swift"
        if "Time" in attrs:
            time, time_source = need("Time"), "header"
        elif swift:   # SWIFT initial conditions carry no time (their a is Scale-factor, or the run's start)
            time, time_source = 0.0, "absent (initial conditions): 0"
        else:
            need("Time")
        redshift = attrs.number("Redshift") if "Redshift" in attrs else None
        head = {"NumPart_ThisFile": pad(this), "NumPart_Total": pad(total),
                "NumPart_Total_HighWord": pad([x >> 32 for x in total]), "MassTable": pad(table, 0.0),
                "Time": time, "Time_source": time_source,
                "BoxSize": self._box(attrs, params),
                "NumFilesPerSnapshot": attrs.number("NumFilesPerSnapshot", "i")
                if "NumFilesPerSnapshot" in attrs else 1}
        if not 0 <= head["NumFilesPerSnapshot"] <= MAX_FILES:
            raise InputError(f"must be 0..{MAX_FILES}", where=f"{self.path}: /Header/NumFilesPerSnapshot",
                             value=head["NumFilesPerSnapshot"])
        found = {key: next(((src, n) for src in (attrs, params, cosmo) for n in names if n in src), None)
                 for key, names in _COSMOLOGY_NAMES.items()}
        for key in _COSMOLOGY:
            head[key] = found[key][0].number(found[key][1]) if found[key] else 0.0
        self.clock = self._clock(attrs, cosmo, params, head, redshift)
        head["Redshift"] = redshift if redshift is not None else self.clock["z"]
        self.cosmology = self._cosmology(found, cosmo if self.code == "swift" else params, head)
        for key in _FLAGS:
            flag = attrs.numbers(key, "i") if key in attrs else [0]
            head[key] = int(any(flag))   # SWIFT writes per-type flag arrays
        for key in _UNITS:   # GADGET-4 / AREPO / GIZMO record their unit system; GADGET-2/3 files do not
            hit = next(((src, n) for src in (attrs, params) for n in _UNIT_NAMES[key] if n in src), None)
            if hit:
                head[key] = hit[0].number(hit[1])
        head.update(format="hdf5", hdf5_layout=layout, Code=self.code, Cosmological=self.clock["cosmological"])
        return head

    def _clock(self, attrs, cosmo, params, head, redshift) -> dict:
        """Scale factor, redshift, the code's own time and whether the run is comoving, each as
        the code writes it (docs/formats.md, "Time, cosmology and physical units"):

        - SWIFT (src/single_io.c write_output_single; src/cosmology.c cosmology_write_model):
          /Cosmology "Cosmological run"; /Header "Scale-factor" and "Redshift"; /Header "Time" is
          the cosmic time in internal time units in every run, never a;
        - GADGET-4 (/Parameters ComovingIntegrationOn), GIZMO (/Header ComovingIntegrationOn),
          AREPO and GADGET-2/3 (no flag: ``codes.gadget_comoving``): /Header "Time" is a in a
          comoving run, the time in internal units otherwise; "Redshift" 1/a - 1 or 0."""
        time = head["Time"]
        flag = next(((src, key) for src, key in ((cosmo, "Cosmological run"), (attrs, "ComovingIntegrationOn"),
                                                  (params, "ComovingIntegrationOn")) if key in src), None)
        if flag is not None:
            comoving, why = bool(flag[0].number(flag[1], "i")), f"{flag[0].where}/{flag[1]}"
        elif self.code == "swift":
            comoving, why = False, "SWIFT file without /Cosmology/Cosmological run"
        else:
            comoving, why = codes.gadget_comoving(time, redshift or 0.0, head["Omega0"], head["OmegaLambda"])
        if self.code == "swift":
            src = next((g for g in (attrs, cosmo) if "Scale-factor" in g), None)
            a = src.number("Scale-factor") if src is not None and comoving else 1.0
            if comoving and src is None:
                a = 1.0 / (1.0 + redshift) if redshift is not None else 0.0
            z = redshift if redshift is not None and comoving else (1.0 / a - 1.0 if comoving and a > 0 else 0.0)
            code_time = time if "Time" in attrs else None
            a_source = f"{src.where}/Scale-factor" if src is not None and comoving else \
                "/Header/Redshift" if comoving else "not comoving: a = 1"
        else:
            a = time if comoving else 1.0
            z = (redshift if redshift is not None else (1.0 / a - 1.0 if a > 0 else 0.0)) if comoving else 0.0
            code_time = None if comoving else time
            a_source = "/Header/Time" if comoving else "not comoving: a = 1"
        if comoving and not a > 0:
            raise InputError(f"the scale factor of a comoving run must be > 0 ({a_source})",
                             where=f"{self.path}: {a_source.split(' ')[0]}", value=a)
        return {"a": a, "z": z, "time": code_time, "time_source": "/Header/Time", "cosmological": comoving,
                "cosmological_source": why, "a_source": a_source}

    def _cosmology(self, found, cosmo, head):
        """The cosmology as the file states it (codes write it under different names and groups)."""
        value = {key: (hit[0].number(hit[1]) if hit else None) for key, hit in found.items()}
        # SWIFT's /Cosmology; in other files /Parameters, where `pipeline interpolate` records them
        extra = {k: cosmo.number(k) for k in ("Omega_k", "w_0", "w_a") if k in cosmo}
        where = sorted({f"{hit[0].where}" for hit in found.values() if hit}) or ["not stated"]
        return Cosmology(Omega_m=head["Omega0"], Omega_Lambda=head["OmegaLambda"], h=head["HubbleParam"],
                         Omega_b=value["OmegaBaryon"], Omega_r=value["OmegaRadiation"] or 0.0,
                         source=", ".join(where), **extra)

    def _box(self, attrs, params) -> float:
        src = attrs if "BoxSize" in attrs else params if "BoxSize" in params else None
        if src is None:
            return 0.0
        sides = src.numbers("BoxSize")
        if len(sides) not in (1, 3) or any(s < 0 for s in sides):
            raise InputError("BoxSize must be one length or three, all >= 0",
                             where=f"{self.path}: {src.where}/BoxSize", value=sides)
        if len(set(sides)) != 1:
            raise InputError("a box with unequal sides is not supported (the stages take one BoxSize)",
                             where=f"{self.path}: {src.where}/BoxSize", value=sides)
        return sides[0]

    def _units(self, attrs, groups) -> dict:
        """cgs value of the file's length, mass, velocity and time units and where they came from."""
        units = _Attrs(self.path, "/Units", groups.get("Units") or {})
        params = _Attrs(self.path, "/Parameters", groups.get("Parameters") or {})
        for src in (units, attrs):   # SWIFT's /Units (pNbody writes the same names into /Header)
            if _SWIFT_UNITS["length_cm"] in src:
                out = {k: src.number(a) for k, a in _SWIFT_UNITS.items() if a in src}
                if "velocity_cm_s" not in out and "time_s" in out:
                    out["velocity_cm_s"] = out["length_cm"] / out["time_s"]
                if not {"length_cm", "mass_g", "velocity_cm_s"} <= set(out):
                    raise InputError("unit lengths, masses and times (or velocities) must all be given",
                                     where=f"{self.path}: {src.where}/Unit mass in cgs (U_M)")
                out["source"] = src.where
                break
        else:
            keys = dict(zip(("length_cm", "mass_g", "velocity_cm_s"), _UNITS))
            hits = {k: next(((s, n) for s in (attrs, params) for n in _UNIT_NAMES[a] if n in s), None)
                    for k, a in keys.items()}
            found = {k: (hit[0].number(hit[1]) if hit else None) for k, hit in hits.items()}
            # GIZMO writes its code units with their 1/h: UnitLength_In_CGS = UNIT_LENGTH_IN_CGS =
            # UnitLength_in_cm / HubbleParam (allvars.h:1135-1137, io.c:4552-4557); units here are
            # without it (kpc, 1e10 Msun), h entering through units["little_h"] as for GADGET
            h = self.header["HubbleParam"]
            for k in ("length_cm", "mass_g"):
                if hits[k] and hits[k][1].endswith("_In_CGS") and h > 0:
                    found[k] *= h
            out = codes.gadget_units()
            del out["time_s"]
            if any(v is not None for v in found.values()):
                where = next(hit[0].where for hit in hits.values() if hit)
                out.update({k: v for k, v in found.items() if v is not None})
                out["source"] = where + ("" if all(v is not None for v in found.values()) else
                                         " (the others: GADGET default)")
        out.setdefault("time_s", out["length_cm"] / out["velocity_cm_s"])
        for key in ("length_cm", "mass_g", "velocity_cm_s", "time_s"):
            if not out[key] > 0:
                raise InputError("a unit must be > 0", where=f"{self.path}: {out['source']} ({key})",
                                 value=out[key])
        out["little_h"] = codes.little_h(self.code, self.clock["cosmological"])
        return out

    def _kernel(self, groups):
        """(kernel name, where it came from, factor stored SmoothingLength -> support radius)."""
        if self.code == "swift":
            hydro = _Attrs(self.path, "/HydroScheme", groups.get("HydroScheme") or {})
            if "Kernel function" in hydro:
                name, source = hydro.text("Kernel function"), "/HydroScheme/Kernel function"
            else:
                name, source = codes.SWIFT_DEFAULT_KERNEL, "SWIFT default (not recorded in the file)"
            found = codes.SWIFT_KERNELS.get(name.strip().lower())
            if found is None:
                raise InputError(f"unknown SWIFT kernel; known: {', '.join(codes.SWIFT_KERNELS)}",
                                 where=f"{self.path}: /HydroScheme/Kernel function", value=name)
            return found[0], source, found[1]   # SWIFT's h has support γh
        config = groups.get("Config") or {}
        named = [k for k in codes.GADGET4_KERNELS if k in config]
        if len(named) > 1:
            raise InputError(f"more than one kernel compiled in: {named}", where=f"{self.path}: /Config")
        if named:
            return codes.GADGET4_KERNELS[named[0]], f"/Config/{named[0]}", 1.0
        default = {"arepo": "cubic spline of TNG's visualisations", "gizmo": "GIZMO default (KERNEL_FUNCTION 3)",
                   "gadget": "GADGET default"}[self.code]
        return "cubic", default, 1.0

    def _periodic(self, groups):
        """(True/False, source): the file's own statement, else the code's rule (docs/formats.md)."""
        params = _Attrs(self.path, "/Parameters", groups.get("Parameters") or {})
        if "InitialConditions:periodic" in params:    # SWIFT's run-time parameter
            return bool(params.number("InitialConditions:periodic", "i")), "/Parameters/InitialConditions:periodic"
        if self.code == "swift":
            cosmological = self.header["Cosmological"]
            return cosmological, ("cosmological run: periodic" if cosmological else
                                  "non-cosmological SWIFT file without InitialConditions:periodic: isolated")
        config = groups.get("Config")
        if self.code == "gadget" and config is not None and self.header["hdf5_layout"] == "gadget4":
            return "PERIODIC" in config, "/Config/PERIODIC"
        return None, "BoxSize"

    # -- fields ---------------------------------------------------------------------------
    def describe(self, ptype: int) -> dict[str, str]:
        return {n: _describe(d, s) for n, (d, s, _) in self._datasets.get(ptype, {}).items()}

    def stored_name(self, ptype: int, name: str):
        found = self._datasets.get(ptype, {}).get(name)
        return None if found is None else found[2]

    def layout(self, ptype: int, name: str):
        """(native dtype, shape) of the dataset, or None if absent."""
        found = self._datasets.get(ptype, {}).get(name)
        return None if found is None else (np.dtype(found[0]).newbyteorder("="), tuple(found[1]))

    def read(self, ptype: int, name: str, out=None):
        """The dataset in native byte order (None if absent); ``out``: an array of ``layout`` to
        fill. ``SmoothingLength`` is scaled to the kernel's support radius (SWIFT: × γ)."""
        layout = self.layout(ptype, name)
        if layout is None:
            return None
        stored = self._datasets[ptype][name][2]
        out = np.empty(layout[1], layout[0]) if out is None else out
        try:
            with h5py.File(self.path, "r") as f:
                if out.size:
                    f[f"PartType{ptype}/{stored}"].read_direct(out)
        except (OSError, KeyError, ValueError, TypeError, RuntimeError, IndexError) as err:
            raise InputError(f"cannot read dataset ({type(err).__name__}: {err})",
                             where=f"{self.path}: /PartType{ptype}/{stored}") from None
        if name == "SmoothingLength" and self._h_factor != 1.0:
            if out.dtype.kind != "f":
                raise InputError("SmoothingLength must be floating point",
                                 where=f"{self.path}: /PartType{ptype}/{stored}", value=str(out.dtype))
            out *= out.dtype.type(self._h_factor)
        return out


def _plain(value):
    arr = np.asarray(value).ravel()
    if arr.dtype.kind in "SO":
        return " ".join(x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x) for x in arr)
    if arr.dtype.kind in "biuf" and arr.size == 1:
        return arr[0].item()
    return [x.item() for x in arr] if arr.dtype.kind in "biuf" else str(value)


def _describe(dtype, shape) -> str:
    return f"{np.dtype(dtype).name}" + (f"[{shape[1]}]" if len(shape) > 1 else "")


def write_file(path, particles: dict, header: dict, layout: str = "gadget3", byteorder: str = "<",
               double: bool = False, ids64: bool = False) -> None:
    """Write one HDF5 snapshot file atomically in the GADGET-2/3 or GADGET-4 layout. GADGET-4
    layout: ``header["Parameters"]`` and ``header["Config"]`` (dicts) add attributes to
    /Parameters (units, ComovingIntegrationOn) and /Config (kernel, PERIODIC)."""
    counts = [len(particles.get(t, {}).get("Coordinates", ())) for t in range(NTYPES)]
    total = [int(x) for x in header["NumPart_Total"]]
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        h = f.create_group("Header").attrs
        h["MassTable"] = np.asarray(header.get("MassTable", [0.0] * NTYPES), "f8")
        for key in ("Time", "Redshift", "BoxSize"):
            h[key] = np.float64(header.get(key, 0.0))
        h["NumFilesPerSnapshot"] = np.int32(header.get("NumFilesPerSnapshot", 1))
        if layout == "gadget4":
            h["NumPart_ThisFile"] = np.asarray(counts, "u8")
            h["NumPart_Total"] = np.asarray(total, "u8")
            p = f.create_group("Parameters").attrs
            for key in _COSMOLOGY + ("BoxSize",):
                p[key] = np.float64(header.get(key, 0.0))
            for key, value in header.get("Parameters", {}).items():   # e.g. units, provenance
                p[key] = value
            config = f.create_group("Config").attrs
            config["NTYPES"] = np.int32(NTYPES)
            for key, value in header.get("Config", {}).items():       # compile options: kernel, PERIODIC
                config[key] = value
        else:
            h["NumPart_ThisFile"] = np.asarray(counts, "u4")
            h["NumPart_Total"] = np.asarray([x & 0xFFFFFFFF for x in total], "u4")
            h["NumPart_Total_HighWord"] = np.asarray([x >> 32 for x in total], "u4")
            for key in _COSMOLOGY:
                h[key] = np.float64(header.get(key, 0.0))
            for key in _FLAGS:
                h[key] = np.int32(header.get(key, 0))
        for t in range(NTYPES):
            fields = particles.get(t, {})
            if not counts[t]:
                continue
            group = f.create_group(f"PartType{t}")
            for name, arr in fields.items():
                arr = np.asarray(arr)
                if len(arr) != counts[t]:
                    raise InputError(f"{len(arr)} rows but {counts[t]} Coordinates",
                                     where=f"{path}: PartType{t}/{name}")
                group.create_dataset(name, data=arr.astype(_dtype(name, arr, byteorder, double, ids64),
                                                           copy=False))


def _dtype(name, arr, byteorder, double, ids64):
    block = lookup(name)
    if block is not None and block.kind == "u":
        kind = "u8" if ids64 else "u4"
        if arr.size and (arr.min() < 0 or arr.max() > np.iinfo(kind).max):
            raise InputError(f"ParticleIDs do not fit {kind} (use ids64=True)", where=name,
                             value=(int(arr.min()), int(arr.max())))
    elif arr.dtype.kind == "f" or block is not None:
        kind = "f8" if double else "f4"
    else:
        kind = arr.dtype.str[1:]
    return np.dtype(byteorder + kind)
