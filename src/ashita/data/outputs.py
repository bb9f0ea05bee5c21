"""Output folders that appear whole: a run is written into a temporary sibling folder, which gets a
manifest (`manifest.json`, written last) and is then renamed into place. A reader sees the previous
complete set, or the new complete set, never a mix; a killed run leaves no partial folder behind
(SIGINT/SIGTERM remove the temporary folder; after SIGKILL the next run into the same place does).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from ashita.data.io import atomic_write_json, read_json, require, set_output_mode
from ashita.errors import AshitaError, FormatError

MANIFEST = "manifest.json"
OUTPUTS_FORMAT = "ashita.outputs/1"
_NEW, _OLD = "ashita-new", "ashita-old"


def _digest(path: Path) -> str:
    sha = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(1 << 20):
            sha.update(block)
    return sha.hexdigest()


def manifest_of(
    folder: Path, info: dict[str, Any] | None = None, names: Iterable[str] | None = None
) -> dict[str, Any]:
    """The manifest document of a folder's files (sorted, with sizes and SHA-256); `names`: only
    these entries of the folder (files, or folders taken whole)."""
    files = {}
    roots = [folder / n for n in names] if names is not None else [folder]
    paths = [p for r in roots for p in ([r] if r.is_file() else r.rglob("*"))]
    for path in sorted(p for p in paths if p.is_file() and p.name != MANIFEST):
        rel = path.relative_to(folder).as_posix()
        files[rel] = {"bytes": path.stat().st_size, "sha256": _digest(path)}
    return {"format": OUTPUTS_FORMAT, **(info or {}), "files": files}


def write_manifest(
    folder: Path, info: dict[str, Any] | None = None, names: Iterable[str] | None = None
) -> None:
    atomic_write_json(folder / MANIFEST, manifest_of(folder, info, names))


def check_manifest(folder: Path, names: Iterable[str] | None = None) -> None:
    """If `folder` has a manifest, check that the files it lists (or those of `names` it lists)
    are there with the recorded sizes and digests; a folder without a manifest passes."""
    path = folder / MANIFEST
    if not path.exists():
        return
    doc = read_json(path)
    require(
        isinstance(doc, dict) and doc.get("format") == OUTPUTS_FORMAT,
        path,
        f"not an {OUTPUTS_FORMAT} manifest",
    )
    files = doc.get("files")
    require(isinstance(files, dict), path, "'files' must be an object")
    wanted = list(files) if names is None else [n for n in names if n in files]
    for name in wanted:
        entry = files[name]
        target = folder / name
        require(
            isinstance(entry, dict) and isinstance(entry.get("sha256"), str),
            path,
            f"bad entry for {name!r}",
        )
        require(target.is_file(), path, f"lists {name} but the folder lacks it (an incomplete set)")
        require(
            target.stat().st_size == entry.get("bytes") and _digest(target) == entry["sha256"],
            path,
            f"{name} differs from the file of this run (a mixed or modified output set)",
        )


def _is_output_set(folder: Path, known: Iterable[str] | None) -> str | None:
    """None if `folder` may be replaced (empty, ashita-made); else the name of a foreign entry."""
    entries = sorted(p.name for p in folder.iterdir())
    if not entries:
        return None
    if MANIFEST in entries:
        with contextlib.suppress(FormatError):
            if read_json(folder / MANIFEST).get("format") == OUTPUTS_FORMAT:
                return None
    allowed = set(known or ()) | {MANIFEST}
    foreign = [e for e in entries if e not in allowed]
    return foreign[0] if foreign else None


def check_out_dir(out_dir: Path, known: Iterable[str] | None = None) -> None:
    """Refuse an --out that cannot become the output folder, before any work is done: a file, or
    a folder holding something other than an earlier ashita output set (it would be replaced)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise AshitaError(f"{out_dir}: --out exists and is not a folder")
    # the nearest existing folder above must be one we can write into: fail now, not after the run
    above = out_dir.absolute().parent
    while not above.exists() and above != above.parent:
        above = above.parent
    if not above.is_dir():
        raise AshitaError(f"{out_dir}: cannot be created ({above} is not a folder)")
    if not os.access(above, os.W_OK | os.X_OK):
        raise AshitaError(f"{out_dir}: cannot be created ({above} is not writable)")
    if out_dir.is_dir():
        foreign = _is_output_set(out_dir, known)
        if foreign is not None:
            raise AshitaError(
                f"{out_dir}: --out holds '{foreign}', which is not an ashita output; the folder is "
                "replaced as a whole, so give a new or empty folder"
            )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(parent: Path, name: str) -> None:
    """Remove temporary folders of runs into `parent/name` whose process is gone (killed)."""
    if not parent.is_dir():
        return
    for entry in parent.iterdir():
        for kind in (_NEW, _OLD):
            prefix = f".{name}.{kind}-"
            if entry.name.startswith(prefix):
                pid_text = entry.name[len(prefix) :].split("-", 1)[0]
                if pid_text.isdigit() and not _alive(int(pid_text)):
                    shutil.rmtree(entry, ignore_errors=True)


@contextlib.contextmanager
def output_set(
    out_dir: str | os.PathLike,
    known: Iterable[str] | None = None,
    info: dict[str, Any] | None = None,
) -> Iterator[Path]:
    """Yield a temporary folder to write a run's files into; on success write its manifest and
    rename it to `out_dir` (replacing an earlier output set there); on failure remove it.

    `known`: names an earlier (manifest-less) output set in `out_dir` may hold; other entries
    there make it a ConfigError-like refusal rather than data loss.
    """
    out_dir = Path(out_dir)
    if out_dir.is_symlink():
        out_dir = out_dir.resolve()
    check_out_dir(out_dir, known)
    parent = out_dir.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(parent, out_dir.name)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.{_NEW}-{os.getpid()}-", dir=parent))
    try:
        yield staging
        write_manifest(staging, info)
        set_output_mode(staging, folder=True)
        if out_dir.exists():
            old = Path(
                tempfile.mkdtemp(prefix=f".{out_dir.name}.{_OLD}-{os.getpid()}-", dir=parent)
            )
            os.replace(out_dir, old)  # onto an empty folder: allowed by rename(2)
            try:
                os.replace(staging, out_dir)
            except BaseException:
                os.replace(old, out_dir)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
