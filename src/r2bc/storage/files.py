"""Files that survive a crash: atomic writes, versioned folders and append-only manifests.

Every file r2bc writes goes through ``atomic_write``: the content goes to a temporary file beside the target,
is flushed to disk, and replaces the target in one rename, so a reader — or the next run after a kill — sees
the old file or the whole new one, never a part. Every folder r2bc makes (a run folder, a session) is a
``FolderKind``: a marker file holding its schema, the r2bc version that made it and its settings, checked by
``open_versioned`` before anything in it is continued.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from r2bc import __version__


def atomic_write(path: Path, write: Callable[[Path], None]) -> Path:
    """Write ``path`` through ``write(temporary_path)``, then replace it in one step (module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # one temporary file per writer: two processes writing one file (the Ray engine's units of a task) would
    # otherwise replace each other's temporary file, and the second rename find none
    tmp = path.with_name(f"{path.name}.{os.getpid()}-{threading.get_ident()}.tmp")
    write(tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def write_text(path: Path, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text))


def write_bytes(path: Path, data: bytes) -> Path:
    return atomic_write(path, lambda p: p.write_bytes(data))


def write_json(path: Path, obj) -> Path:
    return write_text(path, json.dumps(obj, indent=2, default=float) + "\n")


def save_torch(path: Path, obj) -> Path:
    import torch

    return atomic_write(path, lambda p: torch.save(obj, p))


def load_torch(path: Path):
    """A file ``save_torch`` wrote (plain tensors and containers only), or None if there is none yet; a file
    that cannot be read is a one-line error naming it."""
    import torch

    path = Path(path)
    if not path.exists():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path} is corrupt ({exc.__class__.__name__}); move it away to start it again") from None


# ---- versioned folders ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FolderKind:
    """A kind of folder r2bc makes and continues: what it is called, the file that marks it and its schema."""

    noun: str
    """What the messages call it: "run folder", "session"."""
    marker: str
    """The file holding schema, version and settings: config.json, session.json."""
    schema: str
    option: str
    """The command-line option that picks another one (--out, --session)."""


def open_versioned(folder: Path, kind: FolderKind, config: dict, may_differ: tuple = (),
                   extra: Optional[dict] = None) -> Optional[dict]:
    """Check that an existing ``folder`` is a ``kind`` made by this r2bc version with these settings (every key
    of ``config`` but ``may_differ``) and return its marker's content; or create the folder with its marker
    (with ``extra`` beside the settings) and return None. Anything else is refused with a one-line reason."""
    folder = Path(folder)
    marker = folder / kind.marker
    if folder.exists() and any(folder.iterdir()) and not marker.exists():
        raise ValueError(f"{folder} exists but is not an r2bc {kind.noun} (no {kind.marker}); choose another "
                         f"{kind.option}")
    if not marker.exists():
        folder.mkdir(parents=True, exist_ok=True)
        write_json(marker, {"schema": kind.schema, "r2bc_version": __version__, "created": time.time(),
                            "config": config, **(extra or {})})
        return None
    try:
        saved = json.loads(marker.read_text())
    except json.JSONDecodeError:
        raise ValueError(f"{marker} is corrupt (not JSON); move the folder away or choose another "
                         f"{kind.option}") from None
    if saved.get("schema") != kind.schema:
        raise ValueError(f"{folder} is not an r2bc {kind.noun} of schema {kind.schema} (found "
                         f"{saved.get('schema')!r})")
    if saved.get("r2bc_version") != __version__:
        made_by = saved.get("r2bc_version")
        raise ValueError(f"{kind.noun} {folder} was made by r2bc {made_by}, this is r2bc {__version__}: going on "
                         f"would mix two versions in one {kind.noun}; finish it with r2bc {made_by} or use another "
                         f"{kind.option}")
    diffs = [f"{k}: folder has {saved['config'].get(k)!r}, command line asks {v!r}"
             for k, v in config.items() if saved["config"].get(k) != v and k not in may_differ]
    if diffs:
        raise ValueError(f"{kind.noun} {folder} was made with other settings ({'; '.join(diffs)}); use the same "
                         f"settings or another {kind.option}")
    return saved


def read_marker(folder: Path, kind: FolderKind) -> dict:
    """The marker of an existing folder of ``kind`` (its schema, version and settings)."""
    marker = Path(folder) / kind.marker
    if not marker.exists():
        raise FileNotFoundError(f"{folder} is not an r2bc {kind.noun} (no {kind.marker})")
    try:
        return json.loads(marker.read_text())
    except json.JSONDecodeError:
        raise ValueError(f"{marker} is corrupt (not JSON)") from None


# ---- append-only manifests -------------------------------------------------------------------------------------

def append_line(path: Path, record: dict) -> None:
    """Append one JSON line and make it durable before returning."""
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def repair_manifest(path: Path) -> None:
    """Drop a last line cut short by a crash, so that new lines start on a line of their own."""
    path = Path(path)
    if not path.exists():
        return
    text = path.read_text()
    if not text or text.endswith("\n"):
        return
    head, _, tail = text.rpartition("\n")
    try:
        json.loads(tail)
        fixed = text + "\n"
    except json.JSONDecodeError:
        fixed = head + "\n" if head else ""
    write_text(path, fixed)


def read_manifest(path: Path) -> list[dict]:
    """The manifest's records; a last line cut short by a crash is ignored."""
    path = Path(path)
    if not path.exists():
        return []
    records = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break  # torn last write
            raise ValueError(f"{path} line {i + 1} is not JSON; the manifest is damaged") from None
    return records
