"""Which files form a snapshot, by name: the members ``snap_007.0 … .N-1`` (or
``.0.hdf5 …``) of a multi-file snapshot, the first file a path names, and the names ``write``
gives (docs/formats.md, "Opening a snapshot"). Nothing here reads a file's content."""
from __future__ import annotations

import glob
import re
from pathlib import Path

from ..errors import InputError

MEMBER = re.compile(r"^(?P<stem>.*)\.(?P<i>\d+)(?P<ext>\.hdf5)?$")


def member_names(first: Path, nfiles: int, quiet: bool = False) -> list[Path] | None:
    """The ``nfiles`` members of the snapshot whose file ``first`` is (None, ``quiet``, when its
    name does not end in ``.<i>`` or ``.<i>.hdf5``; else an InputError)."""
    m = MEMBER.match(first.name)
    if m is None:
        if quiet:
            return None
        raise InputError(f"the header says the snapshot has {nfiles} files, but the file name does not "
                         f"end in .<i> or .<i>.hdf5, so its siblings cannot be named (open it with chunk=True, "
                         f"CLI --chunk, to read this file alone)", where=str(first))
    return [first.with_name(f"{m['stem']}.{i}{m['ext'] or ''}") for i in range(nfiles)]


def resolve(path) -> Path:
    """The first file of the snapshot named by ``path`` (a file or a multi-file prefix)."""
    path = Path(path)
    if path.is_dir():   # GADGET's snapdir_007/: the one snapshot inside
        inside = sorted({p for pat in ("*.0", "*.0.hdf5") for p in path.glob(pat)})
        if len(inside) != 1:
            raise InputError(f"a directory must hold exactly one multi-file snapshot (*.0 or *.0.hdf5), "
                             f"found {[p.name for p in inside]}", where=str(path))
        return inside[0]
    base = path.with_name(path.name[:-5]) if path.name.endswith(".hdf5") else path
    candidates = [path, Path(f"{path}.0"), Path(f"{base}.hdf5"), Path(f"{base}.0.hdf5")]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise InputError(f"no snapshot file (tried {', '.join(c.name for c in dict.fromkeys(candidates))})",
                     where=str(path))


def chunk_index(path) -> int | None:
    """K of a member file ``snap.K`` / ``snap.K.hdf5``; None for another name."""
    m = MEMBER.match(Path(path).name)
    return int(m["i"]) if m else None


def member_files(path) -> list[Path]:
    """The files of the snapshot that ``path`` names, as ``open`` takes it, found by name
    without reading them: ``[path]`` for a file; for a multi-file prefix ``snap_007`` its
    members ``snap_007.0 … .N`` (or ``.0.hdf5 …``) on disk, in index order; [] where none."""
    path = Path(path)
    if path.is_file():
        return [path]
    found = [(int(m["i"]), p) for p in path.parent.glob(glob.escape(path.name) + ".*")
             if (m := MEMBER.match(p.name)) and m["stem"] == path.name]
    return [p for _, p in sorted(found)]


def snapshot_of(file) -> str:
    """The name ``open`` takes for the snapshot a file belongs to: a member ``snap_007.K``
    (``snap_007.K.hdf5``) of a multi-file snapshot whose ``.0`` exists stands for its prefix
    ``snap_007``; any other file for itself."""
    m = MEMBER.match(Path(file).name)
    if m and Path(file).with_name(f"{m['stem']}.0{m['ext'] or ''}").exists():
        return str(Path(file).with_name(m["stem"]))
    return str(file)


def file_names(path, suffix: str, nfiles: int) -> list[Path]:
    """The files ``write`` creates: ``path`` or ``path.0 … path.N-1``, each + ``suffix``
    (HDF5: ``.hdf5``, not doubled when ``path`` ends in it)."""
    path = Path(path)
    if suffix:
        base = path.with_name(path.name[:-len(suffix)]) if path.name.endswith(suffix) else path
        return [Path(f"{base}{suffix}")] if nfiles == 1 else [Path(f"{base}.{i}{suffix}") for i in range(nfiles)]
    return [path] if nfiles == 1 else [Path(f"{path}.{i}") for i in range(nfiles)]
