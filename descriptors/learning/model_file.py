"""A fitted model as one ``.safetensors`` file, and the digest of its weights.

The file holds the network's weights (``weights.<name>``), extra arrays (a descriptor's
input standardisation, say) and the descriptor's JSON metadata (its class, format,
parameters, curves); safetensors never runs code on loading, unlike pickle.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shapebench.geometry.jsonable import jsonable


def save_checkpoint(path: str | Path, state_dict: dict[str, torch.Tensor],
                    arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> Path:
    """Write weights, extra arrays and JSON metadata to one ``.safetensors`` file."""
    from safetensors.torch import save_file

    tensors = {f"weights.{k}": v.detach().cpu().contiguous() for k, v in state_dict.items()}
    for name, value in arrays.items():
        tensors[name] = torch.from_numpy(np.ascontiguousarray(value))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata={"shapebench": json.dumps(jsonable(metadata, fallback=repr))})
    return path


def weights_digest(state_dict: dict[str, torch.Tensor], arrays: dict[str, np.ndarray],
                   extra: Any = None) -> str:
    """SHA-1 of a model's weights, its extra arrays and a JSON-able ``extra`` (the cache key)."""
    digest = hashlib.sha1()
    for name, tensor in sorted(state_dict.items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    for name, value in sorted(arrays.items()):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    digest.update(json.dumps(extra, sort_keys=True).encode())
    return digest.hexdigest()


def load_checkpoint(path: str | Path, label: str = "shapebench"
                    ) -> tuple[dict[str, torch.Tensor], dict[str, np.ndarray], dict[str, Any]]:
    """Read a file written by :func:`save_checkpoint` (no pickle involved); ``label``
    names the expected kind of checkpoint in the errors."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no {label} checkpoint at {path}")
    state, arrays = {}, {}
    try:
        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata() or {}
            for key in handle.keys():
                tensor = handle.get_tensor(key)
                if key.startswith("weights."):
                    state[key[len("weights."):]] = tensor
                else:
                    arrays[key] = tensor.numpy()
    except Exception as exc:  # safetensors raises its own error types
        raise ValueError(f"{path} is not a readable {label} checkpoint: {exc}") from exc
    if "shapebench" not in meta:
        raise ValueError(f"{path} has no shapebench metadata: not a {label} checkpoint")
    return state, arrays, json.loads(meta["shapebench"])


def read_checkpoint(path: str | Path, class_name: str, fmt: int, label: str,
                    runtime_keys: Sequence[str]) -> tuple[dict[str, torch.Tensor],
                                                          dict[str, np.ndarray], dict[str, Any],
                                                          dict[str, Any]]:
    """:func:`load_checkpoint`, checking the class and format; also the stored parameters
    without the runtime settings (``runtime_keys``), which stay the loading instance's."""
    state, arrays, meta = load_checkpoint(path, label)
    if meta.get("class") != class_name:
        raise ValueError(f"{path} is not a {label} checkpoint")
    if meta.get("format") != fmt:
        raise ValueError(f"{path}: checkpoint format {meta.get('format')} is not {fmt}")
    params = {k: v for k, v in dict(meta.get("params", {})).items() if k not in runtime_keys}
    return state, arrays, meta, params
