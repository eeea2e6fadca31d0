"""The metadata records: the provenance one, and how each record becomes MCAP's ``dict[str, str]``
and back (``config``: the whole config as JSON under ``json``; any other record: a ``str`` value as it
is, every other value JSON-encoded with its key listed in ``_json_keys``)."""
from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import socket
import sys
from functools import lru_cache
from typing import Any, Mapping

from ssr.core.provenance import git_commit_cached, sha256_file
from ssr.records.schema import to_jsonable

PACKAGES = ("numpy", "torch", "pybullet", "mcap", "mcap-protobuf-support", "foxglove-schemas-protobuf",
            "protobuf", "rerun-sdk")


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@lru_cache(maxsize=1)
def cpu_info() -> dict[str, Any]:
    """The processor: ``model`` and instruction-set ``flags`` (Linux ``/proc/cpuinfo``; the
    platform's processor string elsewhere, flags empty), ``machine`` and ``cores`` (os.cpu_count)."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())   # the first processor's values
    except OSError:
        pass
    model = fields.get("model name") or platform.processor() or "unknown"
    flags = (fields.get("flags") or fields.get("Features") or "").split()   # x86 / ARM
    return {"model": model, "flags": sorted(flags), "machine": platform.machine(), "cores": os.cpu_count()}


def environment() -> dict[str, Any]:
    """What a trial's floating point can depend on beyond its inputs (issue 21's noise floor): the
    CPU, torch's vectorised kernel level and thread counts (read only when torch is already
    imported: the records do not need torch), and the thread variables of the environment."""
    torch = sys.modules.get("torch")
    threads: dict[str, Any] = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    kernels = None
    if torch is not None:
        threads.update(torch=torch.get_num_threads(), torch_interop=torch.get_num_interop_threads())
        kernels = torch.backends.cpu.get_cpu_capability()
    return {"cpu": cpu_info(), "torch_cpu_capability": kernels, "threads": threads}


def provenance(checkpoints: Mapping[str, str | os.PathLike] | None = None) -> dict[str, Any]:
    """The ``provenance`` metadata: git commit (``+dirty`` when the tree has changes), package
    versions (torch and pybullet among them), python, hostname, platform, the :func:`environment`
    (CPU model and flags, threads), and ``checkpoints`` {name: sha256} of the given files."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return {"git_commit": git_commit_cached(), "packages": versions, "python": platform.python_version(),
            "hostname": socket.gethostname(), "platform": platform.platform(), "environment": environment(),
            "checkpoints": {k: sha256_file(p) for k, p in (checkpoints or {}).items()}}


def encode_metadata(name: str, record: Any) -> dict[str, str]:
    """One metadata record -> MCAP's dict[str, str] (module docstring)."""
    if name == "config":
        text = record if isinstance(record, str) else json.dumps(to_jsonable(record, "config"), allow_nan=False)
        json.loads(text)  # a config given as a string must already be JSON
        return {"json": text}
    if not isinstance(record, Mapping):
        raise TypeError(f"metadata[{name!r}] must be a dict, got {type(record).__name__}")
    out, encoded = {}, []
    for k, v in record.items():
        if not isinstance(k, str) or k == "_json_keys":
            raise ValueError(f"metadata[{name!r}]: invalid key {k!r}")
        if isinstance(v, str):
            out[k] = v
        else:
            out[k] = json.dumps(to_jsonable(v, f"{name}.{k}"), allow_nan=False)
            encoded.append(k)
    if encoded:
        out["_json_keys"] = json.dumps(encoded)
    return out


def decode_metadata(name: str, data: Mapping[str, str]) -> dict:
    """The inverse of :func:`encode_metadata`."""
    if name == "config" and set(data) == {"json"}:
        return json.loads(data["json"])
    encoded = set(json.loads(data.get("_json_keys", "[]")))
    return {k: json.loads(v) if k in encoded else v for k, v in data.items() if k != "_json_keys"}
