"""Run folders: atomic writes (JSON, CSV, text, figures) and the provenance every run records."""

from __future__ import annotations

import csv
import dataclasses
import errno
import io
import json
import math
import os
import platform
import stat
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

from mjrescue.models.atomic import (  # noqa: F401  (re-exported: one helper everywhere)
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    save_figure,
    save_image,
    save_model,
)

_PACKAGES = ("mjrescue", "mujoco", "dm-control", "gymnasium", "pettingzoo",
             "stable-baselines3", "torch", "numpy", "scipy", "statsmodels", "numba")


def _jsonable(x: Any):
    """``x`` as plain JSON values; NaN and infinities (undefined figures) become ``None``.

    Strict JSON has no NaN/Infinity (``json.dumps`` would write the non-standard
    tokens ``NaN``/``Infinity``, which strict readers reject), so every JSON file the
    project writes carries ``null`` for a figure that is not defined, e.g.
    ``iterations_to_goal`` of a run in which nothing reached the goal.
    """
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _jsonable(dataclasses.asdict(x))  # a nested config (``--set bb={...}``)
    return x


_FLOAT_TAG = "__float__"
_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _tag_nonfinite(x: Any):
    # for caches that must give back exactly what was stored: NaN/inf as a tagged object
    if isinstance(x, dict):
        return {k: _tag_nonfinite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_tag_nonfinite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return {_FLOAT_TAG: "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")}
    return x


def _untag_nonfinite(x: Any):
    if isinstance(x, dict):
        if len(x) == 1 and _FLOAT_TAG in x and x[_FLOAT_TAG] in _NONFINITE:
            return _NONFINITE[x[_FLOAT_TAG]]
        return {k: _untag_nonfinite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_untag_nonfinite(v) for v in x]
    return x


def to_exact_json(obj: Any):
    """``obj`` as plain JSON values that keep NaN/inf (as ``{"__float__": "nan"}``)."""
    import numpy as np

    def plain(x):
        if isinstance(x, dict):
            return {str(k): plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, np.ndarray):
            return plain(x.tolist())
        if isinstance(x, (float, np.floating)):
            return float(x)
        return _jsonable(x)

    return _tag_nonfinite(plain(obj))


def from_exact_json(obj: Any):
    """The inverse of :func:`to_exact_json` (tagged NaN/inf back to floats)."""
    return _untag_nonfinite(obj)


def dumps_strict(obj: Any, exact: bool = False, **kwargs) -> str:
    """Strict JSON text of ``obj`` (never the tokens NaN/Infinity).

    Undefined figures (NaN, infinities) are written as ``null``, or, with
    ``exact=True`` (for caches read back by the code: the sweep's trial cache,
    evaluation caches), as ``{"__float__": "nan"}`` so that :func:`loads_strict`
    with ``exact=True`` gives back exactly what was written.
    """
    return json.dumps(to_exact_json(obj) if exact else _jsonable(obj), allow_nan=False,
                      **kwargs)


def loads_strict(text: str, exact: bool = False) -> Any:
    """Parse JSON text (``exact=True``: tagged NaN/inf back to floats)."""
    obj = json.loads(text)
    return from_exact_json(obj) if exact else obj


def write_json(path: str | Path, obj: Any, exact: bool = False) -> Path:
    """Write ``obj`` as strict JSON, atomically (undefined figures: see :func:`dumps_strict`)."""
    return atomic_write_text(path, dumps_strict(obj, exact=exact, indent=2, sort_keys=True)
                             + "\n")


#: The largest JSON or CSV file a read of a run folder opens (``manifest.json``,
#: ``latest.json``, ``config.json``, ``metrics.csv``, ...), in bytes: the trainer's are
#: a few kilobytes; anything bigger is refused before it is read.
READ_LIMIT = 64 << 20


def _open_regular(path: Path) -> int:
    """A read-only descriptor of ``path``, refused (:class:`RunError`, one line naming
    it) when ``path`` is a symbolic link or not a regular file (a device such as
    ``/dev/zero``, a FIFO, a folder)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise RunError(f"{path} is a symbolic link; mjrescue reads only regular files "
                           "of a run folder: replace it by the file itself or rerun into "
                           "a new --out") from None
        raise
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = ("a folder" if stat.S_ISDIR(mode) else "a device" if stat.S_ISCHR(mode)
                or stat.S_ISBLK(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "a socket"
                if stat.S_ISSOCK(mode) else "not a regular file")
        raise RunError(f"{path} is {kind}, not a regular file; delete it or rerun into a "
                       "new --out")
    return fd


def read_regular(path: str | Path, limit: int = READ_LIMIT) -> bytes:
    """The bytes of ``path``: a regular file (no symbolic link, device or FIFO) of at
    most ``limit`` bytes; anything else is a :class:`RunError` naming it, before more
    than ``limit`` bytes are read."""
    path = Path(path)
    fd = _open_regular(path)
    with os.fdopen(fd, "rb") as f:
        size = os.fstat(fd).st_size
        data = f.read(limit + 1) if size <= limit else b""
    if size > limit or len(data) > limit:
        raise RunError(f"{path} is {max(size, len(data))} bytes, over the {limit}-byte "
                       "limit of a run folder's JSON and CSV files; it was not written by "
                       "mjrescue: delete it or rerun into a new --out")
    return data


def read_json(path: str | Path, exact: bool = False) -> Any:
    """Read a JSON file (``exact=True``: written with ``write_json(..., exact=True)``):
    a regular file of at most :data:`READ_LIMIT` bytes (:func:`read_regular`)."""
    path = Path(path)
    try:
        return loads_strict(read_regular(path).decode(), exact=exact)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise RunError(f"{path} is corrupt (not valid JSON: {err}); delete it or rerun") from err


def git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or None
    except Exception:
        return None


def provenance() -> dict[str, Any]:
    """Package versions, git commit and machine, for ``config.json`` and reports."""
    versions = {}
    for p in _PACKAGES:
        try:
            versions[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            versions[p] = None
    return {
        "versions": versions,
        "git_commit": git_commit(),
        "machine": machine_description(),
    }


def cpu_model() -> str:
    """The CPU's model name: ``/proc/cpuinfo``'s ``model name`` (Linux), else what
    ``platform`` knows (the processor, or the machine type)."""
    cpu = platform.processor() or platform.machine() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return cpu


def machine_description() -> str:
    return (f"{cpu_model()}, {os.cpu_count()} logical cores, {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}")


# ------------------------------------------------------------ run folders as a boundary
class RunError(ValueError):
    """A run folder's file is missing, corrupt, changed since it was written, not
    trusted, or the folder is in use by another process (the CLI exits with 1)."""


def inside(root: str | Path, name: Any, source: str | Path) -> Path:
    """``root / name`` for a file name read from ``source``, refused unless it stays inside.

    ``name`` must be a relative path string without ``..`` parts, and the resolved
    path (symbolic links followed) must lie inside the resolved ``root``; anything
    else (an absolute path, ``../../x``, a link out of the folder) is a
    :class:`RunError` naming ``source`` and the entry.
    """
    root = Path(root)
    if not isinstance(name, str) or not name or "\x00" in name:
        raise RunError(f"{source}: file entry {name!r} is not a file name; the run folder "
                       "is damaged or was not written by mjrescue")
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts:
        raise RunError(f"{source}: file entry {name!r} points outside the run folder "
                       f"{root}; refusing to read it")
    full = root / rel
    try:
        ok = full.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):
        ok = False
    if not ok:
        raise RunError(f"{source}: file entry {name!r} resolves outside the run folder "
                       f"{root}; refusing to read it")
    return full


def run_subdir(root: str | Path, name: str) -> Path:
    """``root / name``, a folder of the run (e.g. ``checkpoints``), refused
    (:class:`RunError`) when it is a symbolic link or resolves outside ``root``: what
    is written or read there must stay in the run folder."""
    root = Path(root)
    path = root / name
    if path.is_symlink():
        raise RunError(f"{path} is a symbolic link and points outside the run folder "
                       f"{root}; refusing to read it or write into it: remove the link "
                       "or rerun into a new --out")
    if path.exists():
        try:
            ok = path.is_dir() and path.resolve().is_relative_to(root.resolve())
        except (OSError, RuntimeError):
            ok = False
        if not ok:
            raise RunError(f"{path} is not a folder inside the run folder {root}; refusing "
                           "to read it or write into it: remove it or rerun into a new "
                           "--out")
    return path


def sha256_file(path: str | Path, regular: bool = False, limit: int | None = None) -> str:
    """The SHA-256 hex digest of a file's bytes (``regular``: refused unless ``path``
    is a regular file, not a symbolic link, see :func:`read_regular`; ``limit``: refused
    when it holds more bytes, before any is read)."""
    import hashlib

    h = hashlib.sha256()
    with (os.fdopen(_open_regular(Path(path)), "rb") if regular else open(path, "rb")) as f:
        size = os.fstat(f.fileno()).st_size
        if limit is not None and size > limit:
            raise RunError(f"{path} is {size} bytes, over the {limit}-byte limit of a run "
                           "folder's JSON and CSV files; it was not written by mjrescue: "
                           "delete it or rerun into a new --out")
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verify_checksums(root: str | Path, sums: Any, source: str | Path,
                     names: list[str] | None = None) -> dict[str, Path]:
    """Check the files ``sums`` (name -> SHA-256, read from ``source``) inside ``root``.

    ``names``: the entries that must be present (default: all of ``sums``). Returns
    name -> path. A missing entry, a path outside ``root``, a missing file or a
    different digest is a :class:`RunError`; nothing is read beyond the bytes hashed.
    """
    if not isinstance(sums, dict):
        raise RunError(f"{source}: has no checksums (\"sha256\"); it was not written by "
                       "this version of mjrescue's trainer")
    out = {}
    for name in (names if names is not None else list(sums)):
        if name not in sums:
            raise RunError(f"{source}: no checksum for {name!r}; refusing to load it")
        path = inside(root, name, source)
        if not os.path.lexists(path) or (path.is_dir() and not path.is_symlink()):
            raise RunError(f"{source}: names {name!r}, but {path} "
                           + ("is a folder" if path.is_dir() else "does not exist"))
        digest = sha256_file(path, regular=True,
                             limit=READ_LIMIT if name.endswith((".json", ".csv")) else None)
        if digest != sums[name]:
            raise RunError(f"{path} does not match its checksum in {source} (the file "
                           "changed after mjrescue wrote it); refusing to load it")
        out[name] = path
    return out


MANIFEST = "manifest.json"
"""A run folder's checksums: ``{"sha256": {file name: digest}}`` of what the trainer wrote."""


def update_manifest(root: str | Path, names: list[str]) -> Path:
    """Add (or refresh) the SHA-256 digests of ``names`` (files in ``root``) to its manifest."""
    root = Path(root)
    path = root / MANIFEST
    data = {"sha256": {}}
    if path.exists():
        try:
            old = read_json(path)
            if isinstance(old, dict) and isinstance(old.get("sha256"), dict):
                data = old
        except ValueError:
            pass
    for name in names:
        p = root / name
        if p.is_file():
            data["sha256"][name] = sha256_file(p)
        else:
            data["sha256"].pop(name, None)
    return write_json(path, data)


def read_manifest(root: str | Path) -> dict | None:
    """The manifest's ``sha256`` table of ``root``, or None when it has none."""
    path = Path(root) / MANIFEST
    if not path.exists() and not path.is_symlink():
        return None
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("sha256"), dict):
        raise RunError(f"{path} is not a manifest of checksums; delete the run folder "
                       "or rerun")
    return data["sha256"]


class RunLock:
    """An exclusive OS lock of a run folder (``fcntl.flock`` on ``DIR/.lock``).

    The kernel releases it when the process exits, however it exits (also
    ``kill -9``). A second process asking for it gets a :class:`RunError` naming
    the holder's PID, which the holder writes into the lock file.
    """

    NAME = ".lock"

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.path = self.root / self.NAME
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        import fcntl

        self.root.mkdir(parents=True, exist_ok=True)
        try:  # never through a link: the lock file is truncated below
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW
                         | os.O_NONBLOCK, 0o644)
        except OSError as err:
            if err.errno != errno.ELOOP:
                raise
            raise RunError(f"lock file {self.path} is a symbolic link; refusing to write "
                           "through it (its target is left as it is): remove the link or "
                           "choose another --out") from None
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            why = "not a regular file" if not stat.S_ISREG(st.st_mode) else \
                "a hard link to another file"
            raise RunError(f"lock file {self.path} is {why}; refusing to write into it: "
                           "remove it or choose another --out")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunError(f"run folder {self.root} is in use by process {holder} (lock "
                           f"{self.path}); wait for it to end or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            import fcntl

            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def writable_dir(path: str | Path, flag: str = "--out") -> Path:
    """``path`` as a folder this process can write (created if missing), or a
    ``ValueError`` that names ``flag`` and says why it cannot be one."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path} is a file, not a folder; give a folder name")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{flag} {path}: cannot create the folder ({err.strerror or err}); "
                         "give a folder you can write") from err
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {path}: the folder is not writable; give a folder you "
                         "can write")
    return path


def fresh_dir(base: str | Path) -> Path:
    """``base``, or else ``base-2``, ``base-3``, ...: the first that does not exist or is
    an empty folder. The default ``--out`` of the commands that refuse an earlier run's
    folder (``train``, ``export-trajectories``), so that running one twice without
    ``--out`` gives two folders, as RL Baselines3 Zoo numbers its ``logs/<algo>/<env>_N``."""
    base = Path(base)
    path, k = base, 1
    while path.exists() and not (path.is_dir() and not any(path.iterdir())):
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


# ------------------------------------------------------------ metrics.csv
def read_csv_rows(path: Path) -> list[dict]:
    """The rows of a run's ``metrics.csv`` with numbers as numbers (none: empty)."""
    if not path.exists() and not path.is_symlink():
        return []
    try:
        text = read_regular(path).decode()
        rows = [{k: _csv_number(v) for k, v in row.items()}
                for row in csv.DictReader(io.StringIO(text, newline=""))]
    except (UnicodeDecodeError, csv.Error) as err:
        raise RunError(f"{path} is corrupt ({type(err).__name__}: {err}); delete it (the "
                       "evaluations before the checkpoint are then lost) or rerun") from err
    if any(not isinstance(r.get("timesteps"), int) for r in rows):
        raise RunError(f"{path} is corrupt (a row without integer timesteps); delete it "
                       "or rerun")
    return rows


def _csv_number(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return int(f) if f.is_integer() and "." not in str(v) and "e" not in str(v) else f


def write_csv_rows(path: Path, rows: list[dict]) -> None:
    """``rows`` as CSV (the union of their keys, first seen first), atomically."""
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_text(path, buf.getvalue())


#: Metrics drawn by :func:`plot_curves`, first found first (at most four).
CURVE_METRICS = ("success_rate", "mean_return", "mean_reward", "path_ratio",
                 "obstacle_collision_frequency", "iterations_to_goal", "mean_episode_len")


def plot_curves(rows: list[dict], path: Path, title: str = "") -> Path | None:
    """The evaluations of ``metrics.csv`` against timesteps, one panel per metric.

    Drawn on a bare :class:`matplotlib.figure.Figure` with fixed margins: pyplot's import
    and ``tight_layout``'s measuring of every label cost more than a short training's
    evaluations (0.5-0.8 s of a 30 000-step run here)."""
    keys = [k for k in CURVE_METRICS if any(k in r for r in rows)][:4]
    if not rows or not keys:
        return None
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.2 * len(keys), 2.8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(keys), squeeze=False)
    fig.subplots_adjust(left=0.3 / len(keys) + 0.03, right=0.98, bottom=0.18, top=0.8,
                        wspace=0.45)
    x = [r["timesteps"] for r in rows]
    for ax, k in zip(axes[0], keys):
        ax.plot(x, [r.get(k, float("nan")) for r in rows], marker="o")
        ax.set_xlabel("agent-steps")
        ax.set_title(k.replace("_", " "), fontsize=9)
    fig.suptitle(f"{title}: greedy evaluations", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=100)
    return path
