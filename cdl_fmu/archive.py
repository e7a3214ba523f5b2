"""Reproducible FMU archives: a GUID derived from what defines the FMU, fixed timestamps and order.

Two builds of the same sources give byte-identical ``.fmu`` files, and a change to any of them gives
another GUID, so an SSP or a tool's cache that records the GUID stays valid across a rebuild that changed
nothing and refuses one that changed something.

What defines an FMU here: its modelDescription (without the GUID), every archive member, except the
binaries we compile ourselves, which are represented by their sources and compiler flags instead of
their bytes (the same sources compiled by another compiler version are the same FMU). The GUID is a
version-5-style UUID made from the SHA-256 of those, in braces as FMI tools write them.
"""
from __future__ import annotations

import hashlib
import re
import uuid
import zipfile
from pathlib import Path
from typing import Callable, Dict, Iterable, Mapping, Optional

from .files import atomic_path, file_mode

__all__ = ["FIXED_TIME", "read_members", "content_guid", "with_guid", "write_archive", "finalize", "source_digest",
           "file_mode"]

#: every entry's timestamp (the earliest a zip can hold)
FIXED_TIME = (1980, 1, 1, 0, 0, 0)
#: the FMU's identity on the root: FMI 2.0's guid, FMI 3.0's instantiationToken
_GUID_ATTR = re.compile(rb'(<fmiModelDescription\b[^>]*?\s(?:guid|instantiationToken)=")([^"]*)(")', re.DOTALL)


def read_members(fmu: Path) -> Dict[str, bytes]:
    """Every file of an archive, by name (folders dropped)."""
    with zipfile.ZipFile(fmu) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist() if not i.is_dir()}


def with_guid(model_description: bytes, guid: str) -> bytes:
    """The modelDescription with its root's ``guid`` attribute replaced (the rest byte for byte)."""
    out, n = _GUID_ATTR.subn(lambda m: m.group(1) + guid.encode() + m.group(3), model_description, count=1)
    if n != 1:
        raise ValueError("the modelDescription has no guid (or instantiationToken) attribute on fmiModelDescription")
    return out


def content_guid(model_description: bytes, members: Mapping[str, bytes], defined_by: Mapping[str, bytes]) -> str:
    """The GUID of an FMU: SHA-256 over its modelDescription with the GUID blanked, every other member
    (name and bytes, in name order) and, for each member in ``defined_by``, what defines it (its sources)
    in place of its bytes."""
    h = hashlib.sha256(b"cdl-fmu archive 1\0")
    h.update(with_guid(model_description, ""))
    for name in sorted(members):
        if name == "modelDescription.xml":
            continue
        h.update(b"\0" + name.encode() + b"\0")
        h.update(hashlib.sha256(defined_by.get(name, members[name])).digest())
    return "{%s}" % uuid.UUID(bytes=h.digest()[:16], version=5)


def _mode(name: str) -> int:
    return 0o755 if name.startswith("binaries/") else 0o644


def write_archive(dest: Path, members: Mapping[str, bytes]) -> None:
    """Write a zip with the members in name order (modelDescription.xml first), fixed timestamps and
    permissions, deflated; under a temporary name, then renamed."""
    order = sorted(members, key=lambda n: (n != "modelDescription.xml", n))
    with atomic_path(Path(dest)) as tmp:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            for name in order:
                info = zipfile.ZipInfo(name, date_time=FIXED_TIME)
                info.external_attr = (0o100000 | _mode(name)) << 16
                info.create_system = 3  # Unix, so the permissions are read as such everywhere
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, members[name])


def finalize(fmu: Path, members: Dict[str, bytes], defined_by: Optional[Mapping[str, bytes]] = None,
             late: Optional[Callable[[bytes], Mapping[str, bytes]]] = None) -> str:
    """Give an FMU its content GUID and write it reproducibly; returns the GUID.

    ``members``: the archive's files (``modelDescription.xml`` among them); ``defined_by``: members
    represented by their sources in the GUID; ``late``: members made from the final modelDescription
    (a file that records the GUID), called once with the GUID blanked (so what they hold besides it
    counts) and once with the GUID set.
    """
    defined_by = defined_by or {}
    md = members["modelDescription.xml"]
    hashed = dict(members)
    if late is not None:
        hashed.update(late(with_guid(md, "")))
    guid = content_guid(md, hashed, defined_by)
    final = dict(members)
    final["modelDescription.xml"] = with_guid(md, guid)
    if late is not None:
        final.update(late(final["modelDescription.xml"]))
    write_archive(fmu, final)
    return guid


def source_digest(parts: Iterable[bytes]) -> bytes:
    """One byte string standing for a binary: its sources and flags, each length-prefixed."""
    h = hashlib.sha256()
    for p in parts:
        h.update(len(p).to_bytes(8, "little") + p)
    return h.digest()
