"""The report's files: figures and pages written safely, listings and images read safely.

A results folder is shared and may hold planted files, so nothing here follows a symbolic link
or leaves its folder: a figure or page is written to a temporary file of a unique name (pid and
random token) created exclusively without following links, then renamed into place, so two
reports of one experiment never collide and a reader never sees half a file; a listing names
plain files inside its own folder; an image is opened without following links, must be a
regular file and must start as its format does.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import stat
from collections.abc import Callable
from pathlib import Path
from typing import IO

from vsexp.common.errors import VsexpError

FORMATS = ("png", "svg", "pdf")
LISTING = "figures.json"  # [[stem, title], ...] of the plots drawn into a folder, in order
MAX_IMAGE = 64 * 2**20  # bytes: a figure larger than this is not one vsexp drew
MAGIC = {"png": (b"\x89PNG\r\n\x1a\n",), "pdf": (b"%PDF-",), "svg": (b"<?xml", b"<svg")}


def is_plain_name(stem: object) -> bool:
    """A file name of one path component inside its folder: no separator, no '..', no leading
    dot (the temporary files'), no NUL."""
    return (isinstance(stem, str) and 0 < len(stem) <= 200 and not stem.startswith(".")
            and not any(c in stem for c in "/\\\0") and Path(stem).name == stem)


def no_link_folder(folder: Path) -> Path:
    """`folder`, refused if it is a symbolic link (writing or deleting in it would reach
    outside the results folder)."""
    if folder.is_symlink():
        raise VsexpError(f"{folder}: is a symbolic link (to {os.readlink(folder)}); vsexp "
                         "writes figures only into real folders: replace it with a folder")
    return folder


def write_atomic(final: Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Write `final` by `write(file)` into a fresh temporary file beside it, then rename it into
    place; the temporary file is removed on any failure, and `final` is left as it was."""
    folder = final.parent
    folder.mkdir(parents=True, exist_ok=True)
    no_link_folder(folder)
    tmp = folder / f".{final.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp"
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(tmp, flags, 0o644)
    except OSError as e:
        raise VsexpError(f"{tmp}: cannot create the temporary file ({e.strerror or e}); "
                         f"{final} is unchanged") from None
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)  # replaces a link named `final` itself, never its target
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(e, OSError):
            raise VsexpError(f"{final}: could not be written ({e.strerror or e}); the previous "
                             "version, if any, is unchanged") from None
        raise
    return final


def write_bytes(final: Path, data: bytes) -> Path:
    return write_atomic(final, lambda f: f.write(data))


def save(fig, path: Path, fmt: str) -> Path:
    """Write a matplotlib figure to `path` atomically, without dates in its metadata (the same
    results give byte-identical files)."""
    return write_atomic(path, lambda f: fig.savefig(f, format=fmt, metadata=_metadata(fmt)))


def _metadata(fmt: str) -> dict | None:
    if fmt == "png":
        return {"Software": None}
    if fmt == "svg":
        return {"Date": None}
    return {"CreationDate": None}


def write_listing(folder: Path, listing: list[list[str]]) -> Path:
    return write_bytes(folder / LISTING, json.dumps(listing, indent=1).encode())


def read_listing(folder: Path) -> list[tuple[str, str]]:
    """The (stem, title) pairs of the figures drawn into `folder`, from its listing, else its
    figure files by name; a listing entry that is not a plain name inside the folder (a path,
    '..', an absolute path) is refused, since the listing decides what is deleted and shown."""
    path = no_link_folder(folder) / LISTING
    if not path.is_file() or path.is_symlink():
        if not folder.is_dir():
            return []
        return [(p.stem, p.stem) for p in sorted(folder.iterdir())
                if p.suffix.lstrip(".") in FORMATS and is_plain_name(p.stem)]
    try:
        raw = json.loads(read_regular(path, 2**20))
        pairs = [(a, b) for a, b in raw]
    except (ValueError, TypeError):
        raise VsexpError(f"{path}: not a figure listing (expected [[name, title], ...]); "
                         "delete it and run `vsexp report` again") from None
    for stem, title in pairs:
        if not is_plain_name(stem) or not isinstance(title, str):
            raise VsexpError(f"{path}: entry {stem!r} is not a plain file name inside "
                             f"{folder}; delete the listing and run `vsexp report` again")
    return pairs


def read_regular(path: Path, limit: int = MAX_IMAGE, size: int | None = None) -> bytes:
    """The bytes of `path` (the first `size`, or all), opened without following a link;
    refused unless a regular file of at most `limit` bytes."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(path, flags)
    except OSError as e:
        raise VsexpError(f"{path}: cannot be read ({e.strerror or e}; links are not "
                         "followed)") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode) or st.st_size > limit:
            raise VsexpError(f"{path}: not a regular file of at most {limit} bytes")
        return f.read(limit + 1 if size is None else size)


def image_file(path: Path) -> bool:
    """True if `path` is a figure the page may show: a regular file, not a link, inside its
    folder under a plain name, whose first bytes are those of its format."""
    fmt = path.suffix.lstrip(".")
    if fmt not in MAGIC or not is_plain_name(path.stem) or path.parent.is_symlink():
        return False
    try:
        head = read_regular(path, size=64)
    except VsexpError:
        return False
    return head.lstrip().startswith(MAGIC[fmt])
