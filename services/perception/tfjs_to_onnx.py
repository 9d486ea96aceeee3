"""Convert a TF.js convolutional graph model (NHWC) to an ONNX model (NCHW inside) with numpy and onnx only.

The converter covers the ops that MobileNet-style detection graphs are made of (fused/depthwise convolutions,
element-wise arithmetic, Relu/Relu6/Sigmoid, Mean, ConcatV2, ResizeBilinear). It converts the subgraph that
feeds the requested outputs, so a graph's own post-processing tail (for CenterNet: a fixed 128x128 top-100
decode) can be left out and done by the caller.

Layout: the ONNX input stays NHWC like the TF graph (``[1, H, W, 3]``, float32, H and W dynamic); one
Transpose turns it into NCHW, which is what onnxruntime's convolution kernels want, and every 4-D activation
stays NCHW from there on. Outputs are NCHW. ResizeBilinear nodes carry sizes constant-folded for the graph's
reference input size; they become scale-based Resize nodes (scales derived from a static shape pass at that
size), so the model runs at any input size that the network's total stride divides.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import onnx
from numpy.typing import NDArray
from onnx import TensorProto, helper, numpy_helper

from .tfjs import TfjsGraph, TfjsNode, tensor_name

OPSET = 17
IR_VERSION = 8  # old enough for every onnxruntime release that supports opset 17

_NHWC_TO_NCHW_AXIS = {0: 0, 1: 2, 2: 3, 3: 1, -1: 1, -2: 3, -3: 2, -4: 0}
_ELEMENTWISE = {"Mul": "Mul", "Add": "Add", "AddV2": "Add", "Sub": "Sub", "RealDiv": "Div"}
_UNARY = {"Relu": "Relu", "Sigmoid": "Sigmoid", "Identity": "Identity"}


class ConversionError(ValueError):
    """The graph uses an op or a configuration that this converter does not handle."""


def convert(
    graph: TfjsGraph,
    outputs: Sequence[str],
    *,
    reference_hw: tuple[int, int],
    input_name: str = "images",
    metadata: dict[str, str] | None = None,
) -> onnx.ModelProto:
    """Convert the part of ``graph`` that computes ``outputs`` (node names) to an ONNX model.

    ``reference_hw`` is the input height and width the graph was exported for; constant-folded resize sizes
    are interpreted relative to it.
    """
    return _Converter(graph, reference_hw, input_name).run(outputs, metadata or {})


class _Converter:
    def __init__(self, graph: TfjsGraph, reference_hw: tuple[int, int], input_name: str) -> None:
        self.graph = graph
        self.by_name = {n.name: n for n in graph.nodes}
        self.reference_hw = reference_hw
        self.input_name = input_name
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[TensorProto] = []
        self.inputs: list[onnx.ValueInfoProto] = []
        # Static spatial size (H, W) of every 4-D activation at the reference input size.
        self.hw: dict[str, tuple[int, int]] = {}

    # -- graph walk -------------------------------------------------------------------------------------

    def run(self, outputs: Sequence[str], metadata: dict[str, str]) -> onnx.ModelProto:
        for node in self._topological(outputs):
            self._emit(node)
        # Name the outputs after the TF node's last path component ("tower_0/keypoints" -> "keypoints").
        renamed = []
        for name in outputs:
            short = name.rsplit("/", 1)[-1]
            self.nodes.append(helper.make_node("Identity", [self._ref(name)], [short], name=f"{short}_out"))
            renamed.append(helper.make_tensor_value_info(short, TensorProto.FLOAT, [1, None, None, None]))
        onnx_graph = helper.make_graph(self.nodes, "tfjs_graph", self.inputs, renamed, self.initializers)
        model = helper.make_model(
            onnx_graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="guardad-tfjs2onnx"
        )
        model.ir_version = IR_VERSION
        for key, value in metadata.items():
            model.metadata_props.add(key=key, value=value)
        onnx.checker.check_model(model)
        return model

    def _topological(self, outputs: Iterable[str]) -> list[TfjsNode]:
        order: list[TfjsNode] = []
        seen: set[str] = set()
        stack: list[tuple[str, bool]] = [(tensor_name(o)[0], False) for o in outputs]
        while stack:
            name, expanded = stack.pop()
            if expanded:
                order.append(self.by_name[name])
                continue
            if name in seen:
                continue
            seen.add(name)
            node = self.by_name.get(name)
            if node is None:
                raise ConversionError(f"node {name!r} is referenced but not defined")
            stack.append((name, True))
            if node.op != "Const":
                stack.extend((tensor_name(i)[0], False) for i in node.inputs)
        return order

    # -- helpers --------------------------------------------------------------------------------------

    @staticmethod
    def _ref(ref: str) -> str:
        name, index = tensor_name(ref)
        return name if index == 0 else f"{name}:{index}"

    def _const(self, ref: str) -> NDArray[Any]:
        name = tensor_name(ref)[0]
        if name not in self.graph.weights:
            raise ConversionError(f"{name!r} must be a constant here")
        return self.graph.weights[name]

    def _is_const(self, ref: str) -> bool:
        return self.by_name[tensor_name(ref)[0]].op == "Const"

    def _initializer(self, name: str, array: NDArray[Any]) -> str:
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def _node(self, op: str, inputs: list[str], output: str, **attrs: Any) -> str:
        self.nodes.append(helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    # -- op emitters --------------------------------------------------------------------------------------

    def _emit(self, node: TfjsNode) -> None:
        op = node.op
        if op == "Const":
            return  # constants are read directly by the ops that use them
        if op == "Placeholder":
            self._placeholder(node)
        elif op in ("_FusedConv2D", "Conv2D"):
            self._conv(node, depthwise=False)
        elif op in ("FusedDepthwiseConv2dNative", "DepthwiseConv2dNative"):
            self._conv(node, depthwise=True)
        elif op in _ELEMENTWISE:
            self._elementwise(node, _ELEMENTWISE[op])
        elif op in _UNARY:
            self._node(_UNARY[op], [self._ref(node.inputs[0])], node.name)
            self._inherit_hw(node)
        elif op == "Relu6":
            self._relu6(self._ref(node.inputs[0]), node.name)
            self._inherit_hw(node)
        elif op == "Mean":
            self._mean(node)
        elif op == "ConcatV2":
            self._concat(node)
        elif op == "ResizeBilinear":
            self._resize(node)
        else:
            raise ConversionError(f"unsupported op {op} ({node.name})")

    def _placeholder(self, node: TfjsNode) -> None:
        self.inputs.append(
            helper.make_tensor_value_info(self.input_name, TensorProto.FLOAT, [1, "height", "width", 3])
        )
        self._node("Transpose", [self.input_name], node.name, perm=[0, 3, 1, 2])
        self.hw[node.name] = self.reference_hw

    def _inherit_hw(self, node: TfjsNode) -> None:
        # Element-wise ops broadcast: a (1, 1) squeeze-excite gate times a feature map has the map's size.
        sizes = [self.hw[n] for n in (tensor_name(r)[0] for r in node.inputs) if n in self.hw]
        if sizes:
            self.hw[node.name] = max(sizes)

    def _relu6(self, x: str, out: str) -> str:
        lo = self._initializer(f"{out}/min", np.array(0.0, np.float32))
        hi = self._initializer(f"{out}/max", np.array(6.0, np.float32))
        return self._node("Clip", [x, lo, hi], out)

    def _conv(self, node: TfjsNode, *, depthwise: bool) -> None:
        if node.string("data_format") not in ("", "NHWC"):
            raise ConversionError(f"{node.name}: only NHWC graphs are supported")
        kernel = self._const(node.inputs[1])  # TF: [kh, kw, in, out] or depthwise [kh, kw, in, multiplier]
        kh, kw, cin, cout = kernel.shape
        if depthwise:
            weight = kernel.reshape(kh, kw, cin * cout).transpose(2, 0, 1)[:, None, :, :]
            group = cin
        else:
            weight = kernel.transpose(3, 2, 0, 1)
            group = 1
        strides = node.ints("strides")[1:3] or [1, 1]
        dilations = node.ints("dilations")[1:3] or [1, 1]
        padding = node.string("padding")
        if padding not in ("SAME", "VALID"):
            raise ConversionError(f"{node.name}: padding {padding!r} is not supported")
        inputs = [self._ref(node.inputs[0]), self._initializer(f"{node.name}/W", weight.astype(np.float32))]
        fused = node.strings("fused_ops")
        if fused[:1] == ["BiasAdd"]:
            bias = self._const(node.inputs[2]).astype(np.float32)
            inputs.append(self._initializer(f"{node.name}/B", bias))
            fused = fused[1:]
        elif fused:
            raise ConversionError(f"{node.name}: fused ops {fused} are not supported")
        conv_out = node.name if not fused else f"{node.name}/conv"
        self._node(
            "Conv",
            inputs,
            conv_out,
            kernel_shape=[kh, kw],
            strides=strides,
            dilations=dilations,
            group=group,
            # TF SAME pads the extra pixel at the end, which is exactly ONNX SAME_UPPER.
            auto_pad="SAME_UPPER" if padding == "SAME" else "VALID",
        )
        if fused == ["Relu"]:
            self._node("Relu", [conv_out], node.name)
        elif fused == ["Relu6"]:
            self._relu6(conv_out, node.name)
        elif fused:
            raise ConversionError(f"{node.name}: fused activation {fused} is not supported")
        h, w = self.hw[tensor_name(node.inputs[0])[0]]
        if padding == "SAME":
            self.hw[node.name] = (-(-h // strides[0]), -(-w // strides[1]))
        else:
            eff_h, eff_w = (kh - 1) * dilations[0] + 1, (kw - 1) * dilations[1] + 1
            self.hw[node.name] = ((h - eff_h) // strides[0] + 1, (w - eff_w) // strides[1] + 1)

    def _elementwise(self, node: TfjsNode, onnx_op: str) -> None:
        operands: list[str] = []
        for ref in node.inputs[:2]:
            if self._is_const(ref):
                value = self._const(ref).astype(np.float32)
                if value.ndim >= 1 and value.size > 1:
                    # A per-channel NHWC constant ([C] or [1, 1, 1, C]) broadcasts over C = axis 1 in NCHW.
                    value = value.reshape(-1, 1, 1)
                operands.append(self._initializer(f"{node.name}/{len(operands)}", value))
            else:
                operands.append(self._ref(ref))
        self._node(onnx_op, operands, node.name)
        self._inherit_hw(node)

    def _mean(self, node: TfjsNode) -> None:
        axes = sorted(int(a) % 4 for a in np.atleast_1d(self._const(node.inputs[1])))
        if axes != [1, 2] or not node.flag("keep_dims"):
            raise ConversionError(f"{node.name}: only a spatial mean with keep_dims is supported")
        self._node("GlobalAveragePool", [self._ref(node.inputs[0])], node.name)
        self.hw[node.name] = (1, 1)

    def _concat(self, node: TfjsNode) -> None:
        *parts, axis_ref = node.inputs
        axis = _NHWC_TO_NCHW_AXIS[int(self._const(axis_ref))]
        self._node("Concat", [self._ref(p) for p in parts], node.name, axis=axis)
        self._inherit_hw(node)

    def _resize(self, node: TfjsNode) -> None:
        if node.flag("align_corners") or node.flag("half_pixel_centers"):
            raise ConversionError(f"{node.name}: only the legacy (asymmetric) ResizeBilinear is supported")
        out_h, out_w = (int(v) for v in self._const(node.inputs[1]))
        in_h, in_w = self.hw[tensor_name(node.inputs[0])[0]]
        scales = np.array([1.0, 1.0, out_h / in_h, out_w / in_w], np.float32)
        roi = self._initializer(f"{node.name}/roi", np.zeros(0, np.float32))
        scale_name = self._initializer(f"{node.name}/scales", scales)
        self._node(
            "Resize",
            [self._ref(node.inputs[0]), roi, scale_name],
            node.name,
            mode="linear",
            coordinate_transformation_mode="asymmetric",
        )
        self.hw[node.name] = (out_h, out_w)
