"""Read a TF.js graph model (``model.json`` topology + binary weight shards) into plain Python and numpy.

Only the parts of the format that graph models use are read: the GraphDef nodes under ``modelTopology.node``
and the ``weightsManifest`` groups, whose weights are concatenated in manifest order across the group's shard
files. Quantised weights (float16, or uint8/uint16 affine) are expanded to their original dtype here, so that
consumers only ever see float32/int32 arrays.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

_DTYPES: dict[str, type[np.generic]] = {
    "float32": np.float32,
    "int32": np.int32,
    "bool": np.bool_,
    "float16": np.float16,
    "uint8": np.uint8,
    "uint16": np.uint16,
}


class TfjsFormatError(ValueError):
    """The model.json or its weight shards do not form a readable TF.js graph model."""


@dataclass(frozen=True)
class TfjsNode:
    """One GraphDef node: its op, its data inputs (``name`` or ``name:k``) and its raw attributes."""

    name: str
    op: str
    inputs: tuple[str, ...]
    attrs: dict[str, Any] = field(repr=False)

    def ints(self, key: str) -> list[int]:
        return [int(v) for v in self.attrs.get(key, {}).get("list", {}).get("i", [])]

    def string(self, key: str) -> str:
        return base64.b64decode(self.attrs[key]["s"]).decode() if key in self.attrs else ""

    def strings(self, key: str) -> list[str]:
        raw = self.attrs.get(key, {}).get("list", {}).get("s", [])
        return [base64.b64decode(s).decode() for s in raw]

    def flag(self, key: str) -> bool:
        return bool(self.attrs.get(key, {}).get("b", False))


@dataclass(frozen=True)
class TfjsGraph:
    """A graph model: nodes in file order, weights by node name, and the signature's input/output names."""

    nodes: tuple[TfjsNode, ...]
    weights: dict[str, NDArray[Any]]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def node(self, name: str) -> TfjsNode:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)


def tensor_name(ref: str) -> tuple[str, int]:
    """Split a GraphDef input reference ``node:k`` into the node name and output index."""
    name, _, index = ref.partition(":")
    return name, int(index) if index else 0


def load_tfjs_graph(model_json: Path) -> TfjsGraph:
    """Load ``model_json`` and the weight shards it names (looked up beside it)."""
    try:
        spec = json.loads(model_json.read_text())
        topology = spec["modelTopology"]
        manifest = spec["weightsManifest"]
    except (OSError, ValueError, KeyError) as exc:
        raise TfjsFormatError(f"{model_json}: not a TF.js graph model ({exc})") from exc
    nodes = tuple(
        TfjsNode(
            name=n["name"],
            op=n["op"],
            # '^name' inputs are control dependencies: they carry no data.
            inputs=tuple(i for i in n.get("input", []) if not i.startswith("^")),
            attrs=n.get("attr", {}),
        )
        for n in topology["node"]
    )
    weights: dict[str, NDArray[Any]] = {}
    for group in manifest:
        blob = b"".join((model_json.parent / p).read_bytes() for p in group["paths"])
        offset = 0
        for entry in group["weights"]:
            array, offset = _read_weight(entry, blob, offset)
            weights[entry["name"]] = array
        if offset != len(blob):
            raise TfjsFormatError(f"{model_json}: weight group uses {offset} of {len(blob)} bytes")
    signature = spec.get("signature", {})
    return TfjsGraph(
        nodes=nodes,
        weights=weights,
        inputs=tuple(signature.get("inputs", {})),
        outputs=tuple(signature.get("outputs", {})),
    )


def _read_weight(entry: dict[str, Any], blob: bytes, offset: int) -> tuple[NDArray[Any], int]:
    shape = [int(d) for d in entry["shape"]]
    count = int(np.prod(shape)) if shape else 1
    quant = entry.get("quantization")
    stored = np.dtype(_DTYPES[quant["dtype"] if quant else entry["dtype"]])
    end = offset + count * stored.itemsize
    if end > len(blob):
        raise TfjsFormatError(f"weight {entry['name']!r} runs past the end of its shards")
    raw = np.frombuffer(blob, dtype=stored, count=count, offset=offset).reshape(shape)
    target = np.dtype(_DTYPES[entry["dtype"]])
    if quant and stored.kind == "u":
        # Affine quantisation: value = q * scale + min.
        array = (raw.astype(np.float32) * np.float32(quant["scale"]) + np.float32(quant["min"])).astype(
            target
        )
    else:
        array = raw.astype(target)
    return array, end
