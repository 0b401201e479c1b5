"""Files a command writes: whole or not at all, inside the folder the user named, never over
earlier results without ``--force``.

* Atomic writes: every writer goes through :func:`atomic_path` (a temporary name in the same
  folder, fsync, ``os.replace``), so a killed run leaves the old file or the whole new one.
  :func:`atomic_write_text`, :func:`atomic_write_bytes`, :func:`atomic_savez` and
  :func:`atomic_savefig` are the shapes the harness needs.
* Containment: a name read from a file (a manifest's shard, a sweep's ``name:``) is joined to its
  folder by :func:`contained`, which refuses absolute names, ``..`` and anything that resolves
  outside the folder.
* Earlier results: :func:`refuse_overwrite` refuses an output folder (or file) that already
  holds results unless the command was given ``--force``.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path


class OutputError(ValueError):
    """An output path is unusable (outside its folder, earlier results without ``--force``, a
    directory where a file is wanted): a usage error, exit status 2."""


@contextlib.contextmanager
def atomic_path(path: Path | str, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed onto ``path`` when the block ends
    without an exception, removed when it raises (``path`` is then left as it was).

    ``suffix`` keeps an extension writers insist on (``np.savez`` appends ``.npz`` to names
    without it; matplotlib picks the format from it).
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path} is a directory; give a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see the old file or the whole new one."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_savez(path: Path | str, compressed: bool = True, **arrays) -> None:
    """``np.savez_compressed`` (or ``np.savez``) of ``arrays`` to ``path``, atomically."""
    import numpy as np

    with atomic_path(path, suffix=".npz") as tmp:
        (np.savez_compressed if compressed else np.savez)(tmp, **arrays)


def atomic_savefig(fig, path: Path | str, **kwargs) -> Path:
    """``fig.savefig`` to ``path`` atomically (format from ``path``'s extension, PNG by default)."""
    path = Path(path)
    fmt = kwargs.pop("format", None) or (path.suffix[1:] or "png")
    with atomic_path(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp, format=fmt, **kwargs)
    return path


def contained(root: Path | str, name: str | Path, what: str = "name") -> Path:
    """``root / name`` when ``name`` is a plain relative name that stays inside ``root``.

    Raises `OutputError` for an absolute name, a ``..`` part or a path (symbolic links
    included) that resolves outside ``root``; ``what`` says where the name came from.
    """
    root = Path(root)
    p = Path(name)
    if not str(name) or p.is_absolute() or p.anchor or ".." in p.parts:
        raise OutputError(f"{what} {str(name)!r} must be a plain name inside {root}")
    full = root / p
    if not full.resolve().is_relative_to(root.resolve()):
        raise OutputError(f"{what} {str(name)!r} leads outside {root}")
    return full


def safe_name(name: str, what: str = "name") -> str:
    """``name`` when it is one plain path component (no separator, not ``.`` or ``..``)."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name:
        raise OutputError(f"{what} {name!r} must be one plain file name (no '/', not '..')")
    return name


def prepare_out_dir(out: Path | str, results: Iterable[str], force: bool, what: str = "results",
                    create: bool = True) -> Path:
    """Make the output folder ``out`` (``create``; else only check it); refuse it when it is a
    file, or when it already holds any of ``results`` (names relative to ``out``) and ``force``
    is False. Returns ``out``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} is a file; the output must be a directory")
    found = [r for r in results if (out / r).exists()]
    if found and not force:
        raise OutputError(f"{out / found[0]} exists: earlier {what} would be overwritten; "
                          "pass --force to replace them (or choose another --out)")
    if create:
        out.mkdir(parents=True, exist_ok=True)
    return out


def check_out_file(out: Path | str, force: bool, what: str = "output") -> Path:
    """Refuse ``out`` as a file to write when it is a directory, or exists and ``force`` is False."""
    out = Path(out)
    if out.is_dir():
        raise OutputError(f"{out} is a directory; the {what} must be a file name (e.g. {out / 'fig10.png'})")
    if out.exists() and not force:
        raise OutputError(f"{out} exists; pass --force to replace it (or choose another --out)")
    return out
