"""An independent numpy interpreter for TF.js graph models, used to check the ONNX conversion.

It shares no code with ``services.perception`` (its own model.json/weights reader, its own op semantics
written from the TensorFlow op definitions) and evaluates the whole graph as TF.js would, NHWC, in float64,
including the graph's own post-processing tail (max-pool peaks, top-k, box decoding).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

Array = np.ndarray[Any, Any]


def load(model_json: Path) -> tuple[dict[str, dict[str, Any]], dict[str, Array]]:
    spec = json.loads(model_json.read_text())
    nodes = {n["name"]: n for n in spec["modelTopology"]["node"]}
    weights: dict[str, Array] = {}
    for group in spec["weightsManifest"]:
        blob = b"".join((model_json.parent / p).read_bytes() for p in group["paths"])
        pos = 0
        for w in group["weights"]:
            stored = np.dtype((w.get("quantization") or w)["dtype"])
            count = int(np.prod(w["shape"])) if w["shape"] else 1
            value = np.frombuffer(blob, stored, count, pos).reshape(w["shape"])
            pos += count * stored.itemsize
            weights[w["name"]] = (
                value.astype(np.float64) if w["dtype"] == "float32" else value.astype(w["dtype"])
            )
    return nodes, weights


def _s(node: dict[str, Any], key: str) -> str:
    return base64.b64decode(node["attr"][key]["s"]).decode()


def _ints(node: dict[str, Any], key: str) -> list[int]:
    return [int(i) for i in node["attr"][key]["list"]["i"]]


def _pad_same(x: Array, k: tuple[int, int], s: tuple[int, int], value: float = 0.0) -> Array:
    """TF 'SAME' padding: total = max((ceil(in/s)-1)*s + k - in, 0), the odd pixel at the end."""
    pads = []
    for size, kk, ss in ((x.shape[1], k[0], s[0]), (x.shape[2], k[1], s[1])):
        out = -(-size // ss)
        total = max((out - 1) * ss + kk - size, 0)
        pads.append((total // 2, total - total // 2))
    return np.pad(x, ((0, 0), pads[0], pads[1], (0, 0)), constant_values=value)


def _windows(x: Array, k: tuple[int, int], s: tuple[int, int]) -> Array:
    """[N, Ho, Wo, C, kh, kw] views of x (already padded)."""
    return sliding_window_view(x, k, axis=(1, 2))[:, :: s[0], :: s[1]]


def conv2d(x: Array, w: Array, strides: list[int], padding: str) -> Array:
    kh, kw = w.shape[:2]
    s = (strides[1], strides[2])
    if padding == "SAME":
        x = _pad_same(x, (kh, kw), s)
    if kh == kw == 1:
        return np.asarray(np.einsum("nhwc,co->nhwo", x[:, :: s[0], :: s[1]], w[0, 0]))
    return np.asarray(np.einsum("nhwcij,ijco->nhwo", _windows(x, (kh, kw), s), w, optimize=True))


def depthwise(x: Array, w: Array, strides: list[int], padding: str) -> Array:
    kh, kw, c, mult = w.shape
    s = (strides[1], strides[2])
    if padding == "SAME":
        x = _pad_same(x, (kh, kw), s)
    out = np.asarray(np.einsum("nhwcij,ijcm->nhwcm", _windows(x, (kh, kw), s), w, optimize=True))
    return out.reshape(*out.shape[:3], c * mult)


def resize_bilinear_legacy(x: Array, size: Array) -> Array:
    """tf.image.resize_bilinear with align_corners=False, half_pixel_centers=False."""
    n, h, w, c = x.shape
    oh, ow = int(size[0]), int(size[1])
    ys = np.arange(oh) * (h / oh)
    xs = np.arange(ow) * (w / ow)
    y0 = np.floor(ys).astype(int)
    x0 = np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    fy, fx = (ys - y0)[None, :, None, None], (xs - x0)[None, None, :, None]
    top = x[:, y0][:, :, x0] * (1 - fx) + x[:, y0][:, :, x1] * fx
    bottom = x[:, y1][:, :, x0] * (1 - fx) + x[:, y1][:, :, x1] * fx
    return np.asarray(top * (1 - fy) + bottom * fy)


def strided_slice(x: Array, begin: Array, end: Array, strides: Array, node: dict[str, Any]) -> Array:
    attr = node["attr"]
    bm = int(attr.get("begin_mask", {}).get("i", 0))
    em = int(attr.get("end_mask", {}).get("i", 0))
    shrink = int(attr.get("shrink_axis_mask", {}).get("i", 0))
    if int(attr.get("ellipsis_mask", {}).get("i", 0)) or int(attr.get("new_axis_mask", {}).get("i", 0)):
        raise NotImplementedError("ellipsis/new-axis strided slices")
    index: list[Any] = []
    for axis, (b, e, st) in enumerate(zip(begin.tolist(), end.tolist(), strides.tolist(), strict=True)):
        if shrink >> axis & 1:
            index.append(int(b))
            continue
        index.append(slice(None if bm >> axis & 1 else b, None if em >> axis & 1 else e, st))
    return np.asarray(x[tuple(index)])


class Interpreter:
    def __init__(self, model_json: Path) -> None:
        self.nodes, self.weights = load(model_json)

    def run(self, feeds: dict[str, Array], outputs: list[str]) -> dict[str, Array]:
        cache: dict[str, list[Array]] = {k: [v] for k, v in feeds.items()}

        def value(ref: str) -> Array:
            name, _, idx = ref.partition(":")
            if name not in cache:
                cache[name] = self._eval(self.nodes[name], value)
            return cache[name][int(idx) if idx else 0]

        return {o: value(o) for o in outputs}

    def _eval(self, node: dict[str, Any], value: Any) -> list[Array]:
        op, name = node["op"], node["name"]
        inputs = [i for i in node.get("input", []) if not i.startswith("^")]
        if op == "Const":
            return [self.weights[name]]
        args = [value(i) for i in inputs]
        if op in ("_FusedConv2D", "Conv2D", "FusedDepthwiseConv2dNative", "DepthwiseConv2dNative"):
            fn = depthwise if "Depthwise" in op else conv2d
            y = fn(args[0], args[1], _ints(node, "strides"), _s(node, "padding"))
            fused = [
                base64.b64decode(s).decode()
                for s in node["attr"].get("fused_ops", {}).get("list", {}).get("s", [])
            ]
            for f in fused:
                if f == "BiasAdd":
                    y = y + args[2]
                elif f == "Relu":
                    y = np.maximum(y, 0)
                elif f == "Relu6":
                    y = np.clip(y, 0, 6)
                else:
                    raise NotImplementedError(f)
            return [y]
        simple = {
            "Mul": lambda a, b: a * b,
            "Add": lambda a, b: a + b,
            "AddV2": lambda a, b: a + b,
            "Sub": lambda a, b: a - b,
            "FloorDiv": lambda a, b: np.floor_divide(a, b),
            "FloorMod": lambda a, b: np.mod(a, b),
            "Equal": lambda a, b: a == b,
        }
        if op in simple:
            return [np.asarray(simple[op](args[0], args[1]))]
        if op == "Relu":
            return [np.maximum(args[0], 0)]
        if op == "Relu6":
            return [np.clip(args[0], 0, 6)]
        if op == "Sigmoid":
            return [1.0 / (1.0 + np.exp(-args[0]))]
        if op == "Identity":
            return [args[0]]
        if op == "Mean":
            keep = node["attr"].get("keep_dims", {}).get("b", False)
            return [args[0].mean(axis=tuple(np.atleast_1d(args[1]).tolist()), keepdims=keep)]
        if op == "ConcatV2":
            return [np.concatenate(args[:-1], axis=int(args[-1]))]
        if op == "ResizeBilinear":
            attr = node["attr"]
            assert not attr.get("align_corners", {}).get("b") and not attr.get("half_pixel_centers", {}).get(
                "b"
            )
            return [resize_bilinear_legacy(args[0], args[1])]
        if op == "MaxPool":
            k, s = _ints(node, "ksize"), _ints(node, "strides")
            x = args[0]
            if _s(node, "padding") == "SAME":
                x = _pad_same(x, (k[1], k[2]), (s[1], s[2]), value=-np.inf)
            return [_windows(x, (k[1], k[2]), (s[1], s[2])).max(axis=(4, 5))]
        if op == "Cast":
            dst = node["attr"]["DstT"]["type"]
            return [args[0].astype({"DT_FLOAT": np.float64, "DT_INT32": np.int32}[dst])]
        if op == "Reshape":
            return [args[0].reshape(args[1].tolist())]
        if op == "ExpandDims":
            return [np.expand_dims(args[0], int(args[1]))]
        if op == "TopKV2":
            top = int(args[1])
            order = np.argsort(-args[0], axis=-1, kind="stable")[
                ..., :top
            ]  # ties: lower index first, like TF
            return [np.take_along_axis(args[0], order, axis=-1), order.astype(np.int32)]
        if op == "GatherV2":
            return [np.take(args[0], args[1], axis=int(args[2]))]
        if op == "StridedSlice":
            return [strided_slice(args[0], args[1], args[2], args[3], node)]
        raise NotImplementedError(f"op {op} ({name})")
