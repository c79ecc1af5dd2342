"""Atomic file writes: every output goes to a temporary name in the same folder, then is renamed.

A reader never sees half a file, and a job killed mid-write leaves at most a stray ``.tmp-*`` file
that the next write of the same name replaces. Files get the mode an ``open()`` would give them
(``0666`` less the umask), not ``mkstemp``'s private ``0600``.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any


TMP_PREFIX = ".tmp-"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{path.name}-", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_save_image(path: str | os.PathLike, image) -> None:
    """Save an ``(H, W, 3)`` uint8 array (or a PIL image) as PNG or JPEG, chosen by the suffix."""
    from PIL import Image

    img = image if isinstance(image, Image.Image) else Image.fromarray(image)
    buf = io.BytesIO()
    fmt = "JPEG" if Path(path).suffix.lower() in (".jpg", ".jpeg") else "PNG"
    img.save(buf, format=fmt)
    atomic_write_bytes(path, buf.getvalue())


def check_output_path(path, *, kind: str, name: str) -> None:
    """A :class:`~charm3r.errors.ConfigError` now, before any work, if ``path`` cannot be written as
    a ``kind`` (``"file"`` or ``"folder"``): a file where a folder is wanted or the reverse, or a
    place this process may not write. ``name`` is the argument's name for the message."""
    from .errors import ConfigError

    p = Path(path)
    if kind == "folder" and p.exists() and not p.is_dir():
        raise ConfigError(f"{name} {p}: is a file; expected a folder")
    if kind == "file" and p.is_dir():
        raise ConfigError(f"{name} {p}: is a folder; expected a file name")
    if p.exists() and not os.access(p, os.W_OK | (os.X_OK if p.is_dir() else 0)):
        raise ConfigError(f"{name} {p}: not writable")
    parent = p.parent if not p.exists() else None
    while parent is not None and not parent.exists():
        parent = parent.parent
    if parent is not None:
        if not parent.is_dir():
            raise ConfigError(f"{name} {p}: {parent} is a file, so nothing can be created under it")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise ConfigError(f"{name} {p}: cannot create it, {parent} is not writable")
