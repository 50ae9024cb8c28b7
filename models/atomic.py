"""Atomic file writes: a temporary file in the target's folder, then a rename.

Every file the project writes for a run or a report (JSON, CSV, Markdown, PNG
figures, MP4 videos, checkpoints) goes through :func:`atomic_path`: the data is
written to a hidden temporary file next to the target, flushed to disk and
renamed over the target with :func:`os.replace` (atomic on POSIX and Windows).
A write that fails or is interrupted part-way leaves no partial file at the
target and the previous file, if any, untouched; the temporary file is removed.

This module lives in ``models`` (the bottom layer: library code that imports
nothing else of the project and nothing heavy) so that envs
(:func:`mjrescue.envs.rendering.write_mp4`, which must not import
``mjrescue.train``) and ``mjrescue.train.runio`` (which re-exports it) share it.

Example::

    from mjrescue.models.atomic import atomic_path, save_figure
    with atomic_path("out/frames.npy") as tmp:
        np.save(tmp, frames)
    save_figure(fig, "out/curves.png", dpi=120)
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _fsync(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path`` atomically.

    The temporary file sits in ``path``'s folder (so the rename never crosses
    file systems) and keeps ``path``'s suffix (so writers that pick the format
    from the extension, such as matplotlib and imageio, still do). If the body
    raises (also ``KeyboardInterrupt``), the temporary file is deleted and the
    target is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                                suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if not tmp.exists():
            raise OSError(f"writing {path}: the temporary file {tmp} is gone")
        _fsync(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
    return path


def save_figure(fig, path: str | Path, **savefig_kwargs) -> Path:
    """``fig.savefig(path, **savefig_kwargs)``, atomically (matplotlib figure)."""
    path = Path(path)
    savefig_kwargs.setdefault("format", path.suffix.lstrip(".") or "png")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **savefig_kwargs)
    return path


def save_image(path: str | Path, image, **imsave_kwargs) -> Path:
    """``matplotlib.pyplot.imsave(path, image)``, atomically."""
    import matplotlib.pyplot as plt

    path = Path(path)
    imsave_kwargs.setdefault("format", path.suffix.lstrip(".") or "png")
    with atomic_path(path) as tmp:
        plt.imsave(tmp, image, **imsave_kwargs)
    return path


def save_model(model, path: str | Path) -> Path:
    """``model.save(path)`` of a Stable-Baselines3 model (a ``.zip``), atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        model.save(str(tmp))  # the temporary name ends in .zip: SB3 adds nothing
    return path
