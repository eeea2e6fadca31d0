"""Small trained models with a JSON sidecar: save, verify (sha256) and load.

A checkpoint ``X.pt`` holds a dict of tensors (and plain Python values) loadable with
``torch.load(weights_only=True)``; ``X.json`` beside it records how it was made."""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from ssr.core.files import write_text
from ssr.core.provenance import REPO, git_commit, sha256_file

__all__ = ["REPO", "CheckpointError", "git_commit", "load_checkpoint", "read_sidecar", "save_checkpoint", "sha256_file"]


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt, or does not match its sidecar."""


def sidecar_path(path: str | os.PathLike) -> Path:
    return Path(path).with_suffix(".json")


def atomic_torch_save(path: str | os.PathLike, obj) -> str:
    """``torch.save(obj)`` to ``path`` through a temporary file renamed over it; returns the sha256
    of the bytes written (hashed before the rename, so it is this writer's).

    The temporary file is ``<path.name>.tmp`` inside a fresh private folder beside ``path``: two
    writers never share one, and the bytes are those of a plain save, because torch names the
    records inside its zip archive after the file's stem."""
    import torch  # late: ssr.core imports neither torch nor pybullet

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(dir=path.parent, prefix="." + path.name + "."))
    tmp = folder / (path.name + ".tmp")
    try:
        torch.save(obj, tmp)
        digest = sha256_file(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        folder.rmdir()
    return digest


def save_checkpoint(path: str | os.PathLike, payload: dict, sidecar: dict) -> dict:
    """Write ``payload`` atomically to ``path`` and ``sidecar`` (+ sha256, commit, time) beside it.

    Returns the sidecar as written."""
    path = Path(path)
    meta = dict(sidecar)
    meta["sha256"] = atomic_torch_save(path, payload)
    meta.setdefault("commit", git_commit())
    meta["saved_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    meta["size_bytes"] = path.stat().st_size
    write_text(sidecar_path(path), json.dumps(meta, indent=2, sort_keys=True, default=str) + "\n")
    return meta


def read_sidecar(path: str | os.PathLike) -> dict:
    side = sidecar_path(path)
    if not side.exists():
        raise CheckpointError(f"checkpoint sidecar {side} is missing; "
                              "re-create the checkpoint with its training command")
    try:
        return json.loads(side.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint sidecar {side} is not valid JSON ({e})") from e


def check_identity(path: str | os.PathLike, meta: dict, expect: dict | None, make_cmd: str | None = None) -> None:
    """CheckpointError when the sidecar ``meta`` says the checkpoint is something other than
    ``expect`` ({"kind", "task", "fold", "seed", "profile"...: value}): a file copied over another
    one brings its own matching sidecar, so the sha256 alone cannot tell. A key the sidecar lacks
    (older sidecars have no seed) is not checked."""
    wrong = {k: v for k, v in (expect or {}).items() if meta.get(k) is not None and str(meta[k]) != str(v)}
    if wrong:
        says = ", ".join(f"{k}={meta[k]}" for k in wrong)
        asked = ", ".join(f"{k}={v}" for k, v in wrong.items())
        hint = f" Re-create it with: {make_cmd}" if make_cmd else " Restore it from git or re-train it."
        raise CheckpointError(f"checkpoint {path} is {says} by its sidecar, but {asked} was asked for "
                              f"(a file copied or renamed?).{hint}")


def load_checkpoint(path: str | os.PathLike, make_cmd: str | None = None, verify: bool = True,
                    expect: dict | None = None) -> tuple[dict, dict]:
    """Load ``(payload, sidecar)``; refuse a missing file, one whose sha256 differs from the sidecar,
    and one whose sidecar says it is other than ``expect`` (:func:`check_identity`).

    make_cmd: the command that creates this checkpoint, quoted in the error when it is missing."""
    path = Path(path)
    if not path.exists():
        hint = f" Create it with: {make_cmd}" if make_cmd else ""
        raise CheckpointError(f"checkpoint {path} not found.{hint}")
    meta = read_sidecar(path)
    check_identity(path, meta, expect, make_cmd)
    if verify:
        actual = sha256_file(path)
        if meta.get("sha256") != actual:
            raise CheckpointError(
                f"checkpoint {path} has sha256 {actual[:12]}... "
                f"but its sidecar says {str(meta.get('sha256'))[:12]}...; "
                "the file is corrupt or was replaced. Restore it from git or re-train it.")
    try:
        import torch

        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for corrupt zip/pickle data
        raise CheckpointError(f"checkpoint {path} could not be loaded ({type(e).__name__}: {e})") from e
    return payload, meta
