"""Convert the pretrained TFLite face models to ONNX, so the add-on only needs onnxruntime at run time.

Development-only (never shipped): reads a ``.tflite`` flatbuffer with the ``tflite`` schema package and
writes an ONNX model (opset 17, IR version 8) that is a drop-in replacement: the same input and output
names, shapes and NHWC layouts as the TFLite model. Weights are folded to float32 constants at conversion
time (float16 ``DEQUANTIZE`` and sparse ``DENSIFY`` never appear in the ONNX graph).

Layout: TFLite is NHWC, ONNX convolutions and pooling are NCHW. Every TFLite tensor is tracked together
with the layout its ONNX value is stored in: a tuple ``perm`` of TFLite axes, ``onnx_value.shape[i] ==
tflite_shape[perm[i]]``, which may leave out size-1 axes (the MLP-Mixer runs on 2-D values). So a run of
convolutions stays NCHW end to end and a Transpose is only inserted where an op needs a layout the value
is not in yet (RESHAPE, graph outputs, ...). Layout-aware ops (elementwise, CONCATENATION, MEAN/SUM,
STRIDED_SLICE, PAD) remap their axes instead, and TRANSPOSE becomes a pure relabelling.

Speed (onnxruntime, CPU provider): 1x1 convolutions outside NCHW become Gemm/MatMul, TF's spelled-out
layer normalisation becomes one LayerNormalization, and (``nchwc=True``, the default) the graph is shaped
for onnxruntime's x86 NCHWc kernels: PRELU as depthwise 1x1 convs, zero channel padding as identity 1x1
convs, channel counts widened to a multiple of 16. Without that the landmark model ran 2x slower than
LiteRT; with it every model is within about 10 % of LiteRT or faster (``--bench``).

Usage::

    python training/tflite_to_onnx.py IN.tflite OUT.onnx   # convert one model
    python training/tflite_to_onnx.py --all                # rebuild models/ via training/build_models.py
    python training/tflite_to_onnx.py --bench              # time ONNX (onnxruntime) vs TFLite (ai-edge-litert)
"""
from __future__ import annotations

import argparse
import hashlib
import re
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import tflite
from onnx import TensorProto, helper, numpy_helper
from tflite.ActivationFunctionType import ActivationFunctionType as Act
from tflite.BuiltinOperator import BuiltinOperator
from tflite.Padding import Padding
from tflite.TensorType import TensorType

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ROOT / ".cache" / "model_sources"
MODELS = ROOT / "models"
# The models converted by ``--all`` (TFLite file stem == ONNX file stem).
FACE_MODELS = ("face_detector", "face_landmarks_detector", "face_blendshapes", "iris_landmark",
               "face_detection_full_range_sparse")

OPSET = 17
IR_VERSION = 8
NCHW = (0, 3, 1, 2)  # perm that stores an NHWC TFLite tensor as an NCHW ONNX value

OP_NAMES = {v: k for k, v in vars(BuiltinOperator).items() if not k.startswith("_")}
NUMPY_TYPES = {
    TensorType.FLOAT32: np.float32, TensorType.FLOAT16: np.float16, TensorType.INT32: np.int32,
    TensorType.INT64: np.int64, TensorType.INT8: np.int8, TensorType.UINT8: np.uint8,
    TensorType.INT16: np.int16, TensorType.BOOL: np.bool_,
}


def identity(rank: int) -> tuple[int, ...]:
    return tuple(range(rank))


def inverse(perm) -> tuple[int, ...]:
    inv = [0] * len(perm)
    for i, p in enumerate(perm):
        inv[p] = i
    return tuple(inv)


def full_perm(perm, rank: int) -> tuple[int, ...]:
    """A layout completed with the unit axes it leaves out (in their TFLite order)."""
    return tuple(perm) + tuple(a for a in range(rank) if a not in perm)


def as_layout(array: np.ndarray, perm) -> np.ndarray:
    """A TFLite-layout constant stored in layout ``perm``."""
    return np.transpose(array, full_perm(perm, array.ndim)).reshape([array.shape[a] for a in perm])


def covers(perm, shape) -> bool:
    """Whether layout ``perm`` can hold a tensor of ``shape`` (it may only leave out size-1 axes)."""
    return all(a in perm for a, d in enumerate(shape) if d != 1)


def sanitize(name: str) -> str:
    """A readable ONNX value name from a TFLite tensor name (which may join several names with ';')."""
    name = name.split(";")[0]
    return re.sub(r"[^A-Za-z0-9_./:\-]", "_", name) or "t"


class Converter:
    """One TFLite subgraph -> one ONNX graph. Handlers in ``OPS`` are small functions ``(converter, op)``."""

    def __init__(self, data: bytes, nchwc: bool = True):
        self.data = data
        # shape the graph for onnxruntime's NCHWc kernels (op_prelu, op_pad, pad_channels)
        self.nchwc = nchwc
        self.model = tflite.Model.GetRootAsModel(data, 0)
        if self.model.SubgraphsLength() != 1:
            raise NotImplementedError("only single-subgraph TFLite models are supported")
        self.graph = self.model.Subgraphs(0)
        self.tensors = [self.graph.Tensors(i) for i in range(self.graph.TensorsLength())]
        self.shapes = [tuple(int(d) for d in t.ShapeAsNumpy()) if t.ShapeLength() else () for t in self.tensors]
        self.consts: dict[int, np.ndarray] = {}  # tensor index -> constant value (TFLite layout)
        for i, t in enumerate(self.tensors):
            raw = self._buffer(t.Buffer())
            if raw is not None and len(raw):
                self.consts[i] = self._decode_constant(t, self.shapes[i], raw)
        # tensor index -> {perm: ONNX value name}; the first entry is the tensor's "home" layout.
        self.values: dict[int, dict[tuple[int, ...], str]] = {}
        self.nodes: list[onnx.NodeProto] = []
        self.bcast: dict[tuple, str] = {}  # (tensor, layout, rank) -> broadcast-ready constant
        self.real_channels: dict[int, int] = {}  # widened tensors (see pad_channels) -> real channel count
        self.initializers: list[onnx.TensorProto] = []
        self.used_names: set[str] = set()

    # ------------------------------------------------------------------ flatbuffer helpers
    def _buffer(self, index: int):
        buf = self.model.Buffers(index)
        if buf is None:
            return None
        if buf.Offset() > 1:  # large models keep buffers after the flatbuffer
            return np.frombuffer(self.data, np.uint8, count=buf.Size(), offset=buf.Offset())
        return None if buf.DataIsNone() else buf.DataAsNumpy()

    @staticmethod
    def _decode_constant(tensor, shape, raw: np.ndarray) -> np.ndarray:
        values = np.frombuffer(raw.tobytes(), dtype=NUMPY_TYPES[tensor.Type()])
        if tensor.Sparsity() is not None:
            return densify(values, shape, tensor.Sparsity())
        return values.reshape(shape).copy()

    def opcode(self, op) -> str:
        code = self.model.OperatorCodes(op.OpcodeIndex())
        return OP_NAMES.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "CUSTOM")

    @staticmethod
    def options(op, cls):
        table = op.BuiltinOptions()
        opts = cls()
        if table is None:
            raise ValueError(f"missing {cls.__name__}")
        opts.Init(table.Bytes, table.Pos)
        return opts

    # ------------------------------------------------------------------ ONNX value bookkeeping
    def fresh(self, hint: str) -> str:
        name, k = hint, 1
        while name in self.used_names:
            k += 1
            name = f"{hint}_{k}"
        self.used_names.add(name)
        return name

    def node(self, op_type: str, inputs: list[str], hint: str, n_out: int = 1, **attrs) -> list[str]:
        outs = [self.fresh(hint if n_out == 1 else f"{hint}_{i}") for i in range(n_out)]
        self.nodes.append(helper.make_node(op_type, inputs, outs, name=outs[0], **attrs))
        return outs

    def initializer(self, array: np.ndarray, hint: str) -> str:
        name = self.fresh(hint)
        array = np.ascontiguousarray(array)
        if array.dtype == np.float64:
            array = array.astype(np.float32)
        self.initializers.append(numpy_helper.from_array(array, name))
        return name

    def const_int64(self, values, hint: str) -> str:
        return self.initializer(np.asarray(values, dtype=np.int64), hint)

    def name_of(self, idx: int) -> str:
        return sanitize(self.tensors[idx].Name().decode())

    def set(self, idx: int, name: str, perm) -> None:
        self.values.setdefault(idx, {})[tuple(perm)] = name

    def home(self, idx: int) -> tuple[int, ...]:
        """The layout a tensor's value was produced in (constants: TFLite layout)."""
        if idx in self.values:
            return next(iter(self.values[idx]))
        if idx in self.consts:
            return identity(len(self.shapes[idx]))
        raise KeyError(f"tensor {idx} ({self.name_of(idx)}) has no value yet")

    def get(self, idx: int, perm=None) -> str:
        """ONNX value name of tensor ``idx`` stored in layout ``perm`` (default: its home layout)."""
        perm = self.home(idx) if perm is None else tuple(perm)
        have = self.values.get(idx, {})
        if perm in have:
            return have[perm]
        if idx in self.consts:  # constants are transposed at conversion time
            name = self.initializer(as_layout(self.consts[idx], perm), self.name_of(idx))
        else:
            src_perm, src = next(iter(have.items()))
            name = self.transpose(src, src_perm, perm, self.shapes[idx], self.name_of(idx) + "_t")
        self.set(idx, name, perm)
        return name

    def transpose(self, src: str, src_perm, perm, tfl_shape, hint: str) -> str:
        """Emit the Transpose and/or Reshape that turns a value in layout ``src_perm`` into ``perm``."""
        target = [tfl_shape[a] for a in perm]
        if [a for a in src_perm if tfl_shape[a] != 1] == [a for a in perm if tfl_shape[a] != 1]:
            return self.node("Reshape", [src, self.const_int64(target, hint + "_shape")], hint)[0]
        # order the source axes as the target wants them (axes the target leaves out are size 1: last)
        rank = len(src_perm)
        order = sorted(range(rank), key=lambda i: perm.index(src_perm[i]) if src_perm[i] in perm else len(perm) + i)
        out = self.node("Transpose", [src], hint, perm=order)[0]
        if [src_perm[i] for i in order] != list(perm):
            out = self.node("Reshape", [out, self.const_int64(target, hint + "_shape")], hint)[0]
        return out

    def broadcast_operand(self, idx: int, perm, rank: int) -> str:
        """Tensor ``idx`` made broadcast-compatible (TFLite numpy rules) with a rank-``rank`` value in ``perm``."""
        shape = self.shapes[idx]
        if len(shape) == rank:
            return self.get(idx, perm)
        full = (1,) * (rank - len(shape)) + shape
        if idx in self.consts:
            key = (idx, tuple(perm), rank)
            if key not in self.bcast:
                self.bcast[key] = self.initializer(as_layout(self.consts[idx].reshape(full), perm), self.name_of(idx))
            return self.bcast[key]
        src = self.get(idx, identity(len(shape)))
        hint = self.name_of(idx) + "_b"
        reshaped = self.node("Reshape", [src, self.const_int64(full, hint + "_shape")], hint)[0]
        return self.transpose(reshaped, identity(rank), perm, full, hint)

    def activation(self, name: str, act: int, hint: str) -> str:
        if act == Act.NONE:
            return name
        if act == Act.RELU:
            return self.node("Relu", [name], hint + "_relu")[0]
        if act in (Act.RELU6, Act.RELU_N1_TO_1):
            lo, hi = (0.0, 6.0) if act == Act.RELU6 else (-1.0, 1.0)
            bounds = [self.initializer(np.float32(v), hint + b) for v, b in ((lo, "_lo"), (hi, "_hi"))]
            return self.node("Clip", [name, *bounds], hint + "_clip")[0]
        if act == Act.TANH:
            return self.node("Tanh", [name], hint + "_tanh")[0]
        raise NotImplementedError(f"fused activation {act}")

    # ------------------------------------------------------------------ channel padding
    def pad_channels(self, skipped: set[int]) -> None:
        """Widen convolution-land tensors to a multiple of CHANNEL_BLOCK channels.

        onnxruntime's NCHWc kernels need block-aligned channel counts for depthwise convolutions, pooling
        and additions; a BlazeFace detector with 24/28/42/88 channels otherwise drops back to NCHW and
        reorders around those ops. Tensors are widened by groups that must share a channel count (an
        elementwise op's inputs and output, a depthwise conv's input and output, ...) and only where every
        producer and consumer is an op whose handler pads its weights to match (``_paddable``);
        convolutions and channel PADs (identity 1x1 convs) separate the groups. The extra channels hold
        finite values (zeros, or 0.5 after a sigmoid) that only per-channel ops and zero weights see, so
        they never reach a real channel; everything else sees real widths."""
        parent: dict[int, int] = {}

        def find(t):
            while parent.setdefault(t, t) != t:
                t = parent[t]
            return t

        bad: set[int] = set()
        for k, (ins, outs) in enumerate(self.io):
            data = [t for t in ins if t >= 0 and t not in self.consts] + list(outs)
            if k in skipped or not _paddable(self, k):
                bad.update(data)
                continue
            for t in data:
                find(t)
            if self.opcodes[k] != "CONV_2D" and _channel_pad(self, k) is None:  # same channel count: one group
                for t in data[1:]:
                    parent[find(t)] = find(data[0])
        bad.update(int(t) for t in self.graph.InputsAsNumpy())
        bad.update(int(t) for t in self.graph.OutputsAsNumpy())
        groups: dict[int, list[int]] = {}
        for t in parent:
            groups.setdefault(find(t), []).append(t)
        for members in groups.values():
            if any(m in bad or len(self.shapes[m]) != 4 for m in members):
                continue
            for m in members:
                n, h, w, ch = self.shapes[m]
                wide = -(-ch // CHANNEL_BLOCK) * CHANNEL_BLOCK
                if wide != ch:
                    self.real_channels[m] = ch
                    self.shapes[m] = (n, h, w, wide)

    # ------------------------------------------------------------------ driver
    def convert(self) -> onnx.ModelProto:
        g = self.graph
        inputs, outputs = list(g.InputsAsNumpy()), list(g.OutputsAsNumpy())
        graph_inputs = []
        for idx in inputs:
            name = self.tensors[idx].Name().decode()
            self.used_names.add(name)
            self.set(idx, name, identity(len(self.shapes[idx])))
            graph_inputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, self.shapes[idx]))
        out_names = [self.tensors[i].Name().decode() for i in outputs]
        self.used_names.update(out_names)
        ops = [g.Operators(k) for k in range(g.OperatorsLength())]
        self.opcodes = [self.opcode(op) for op in ops]
        self.io = [_io(op) for op in ops]
        self.users: dict[int, list[int]] = {}  # tensor -> consumer op indices (-1: graph output)
        for k, (ins, _) in enumerate(self.io):
            for t in ins:
                self.users.setdefault(t, []).append(k)
        for t in outputs:
            self.users.setdefault(t, []).append(-1)
        done = set()
        for k, op in enumerate(ops):  # fold weights first: fp16 DEQUANTIZE, DENSIFY of constants
            if self.opcodes[k] in FOLDABLE and all(t in self.consts for t in self.io[k][0]):
                OPS[self.opcodes[k]](self, op)
                done.add(k)
        fused = {}  # index of a pattern's last op -> function emitting the fused ONNX node(s)
        for k in range(len(ops)):
            for matcher in FUSIONS:
                hit = None if k in done else matcher(self, k)
                if hit:
                    covered, emit = hit
                    done.update(covered)
                    fused[max(covered)] = emit
        if self.nchwc:
            self.pad_channels(done)
        for k, op in enumerate(ops):
            if k in fused:
                fused[k]()
            if k in done:
                continue
            handler = OPS.get(self.opcodes[k])
            if handler is None:
                raise NotImplementedError(f"TFLite op {self.opcodes[k]} (operator {k}) is not supported")
            handler(self, op)
        graph_outputs = []
        for idx, name in zip(outputs, out_names):
            value = self.get(idx, identity(len(self.shapes[idx])))
            self.rename(value, name)
            graph_outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, self.shapes[idx]))
        self.prune()
        graph = helper.make_graph(self.nodes, "mimic_tflite_to_onnx", graph_inputs, graph_outputs, self.initializers)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                  producer_name="mimic.training.tflite_to_onnx", ir_version=IR_VERSION)
        model.doc_string = f"converted from TFLite, sha256 {hashlib.sha256(self.data).hexdigest()}"
        onnx.checker.check_model(model, full_check=True)
        return model

    def rename(self, old: str, new: str) -> None:
        """Give a graph output its TFLite name: rename the producing node's output, or add an Identity."""
        if old == new:
            return
        produced = any(old in n.output for n in self.nodes)
        is_output_already = any(new in n.output for n in self.nodes)
        if not produced or is_output_already:
            self.nodes.append(helper.make_node("Identity", [old], [new], name=new))
            return
        for n in self.nodes:
            for field in (n.input, n.output):
                for i, v in enumerate(field):
                    if v == old:
                        field[i] = new

    def prune(self) -> None:
        """Drop nodes and initializers nothing uses (e.g. layouts materialized but not consumed)."""
        needed = {self.tensors[i].Name().decode() for i in self.graph.OutputsAsNumpy()}
        keep = []
        for n in reversed(self.nodes):
            if any(o in needed for o in n.output):
                keep.append(n)
                needed.update(n.input)
        self.nodes = keep[::-1]
        self.initializers = [t for t in self.initializers if t.name in needed]


# ---------------------------------------------------------------------- sparse weights
def _index_vector(kind: int, table) -> np.ndarray:
    cls = {1: tflite.Int32Vector, 2: tflite.Uint16Vector, 3: tflite.Uint8Vector}[kind]
    vec = cls()
    vec.Init(table.Bytes, table.Pos)
    return vec.ValuesAsNumpy().astype(np.int64)


def densify(values: np.ndarray, shape: tuple[int, ...], sparsity) -> np.ndarray:
    """Expand a TFLite sparse tensor (per-level DENSE / SPARSE_CSR metadata in traversal order, optional
    block dimensions) into a dense array of ``shape``."""
    order = [int(v) for v in sparsity.TraversalOrderAsNumpy()]
    block_map = [int(v) for v in sparsity.BlockMapAsNumpy()] if sparsity.BlockMapLength() else []
    rank = len(shape)
    pos = np.zeros(1, np.int64)  # position of each partial path within the current level
    coords = np.zeros((1, len(order)), np.int64)  # expanded-dimension coordinates of each path
    block_size = {}
    for level in range(sparsity.DimMetadataLength()):
        meta = sparsity.DimMetadata(level)
        dim = order[level]
        if meta.Format() == 0:  # DENSE
            size = meta.DenseSize()
            if dim >= rank:
                block_size[dim] = size
            child = np.arange(size, dtype=np.int64)
            coords = np.repeat(coords, size, axis=0)
            coords[:, dim] = np.tile(child, len(pos))
            pos = (pos[:, None] * size + child[None, :]).ravel()
        else:  # SPARSE_CSR
            segments = _index_vector(meta.ArraySegmentsType(), meta.ArraySegments())
            indices = _index_vector(meta.ArrayIndicesType(), meta.ArrayIndices())
            starts, counts = segments[pos], segments[pos + 1] - segments[pos]
            new_pos = np.concatenate([np.arange(s, s + c) for s, c in zip(starts, counts)]) if len(pos) else pos
            coords = np.repeat(coords, counts, axis=0)
            coords[:, dim] = indices[new_pos]
            pos = new_pos.astype(np.int64)
    dense_coords = coords[:, :rank].copy()
    for b, dim in enumerate(block_map):
        dense_coords[:, dim] = dense_coords[:, dim] * block_size[rank + b] + coords[:, rank + b]
    out = np.zeros(shape, values.dtype)
    out[tuple(dense_coords.T)] = values[pos]
    return out


# ---------------------------------------------------------------------- op handlers
def _io(op):
    return [int(i) for i in op.InputsAsNumpy()], [int(i) for i in op.OutputsAsNumpy()]


def fit(array: np.ndarray, axis: int, size: int) -> np.ndarray:
    """Zero-pad ``array`` along ``axis`` to ``size`` (weights matching widened channels)."""
    extra = size - array.shape[axis]
    if extra == 0:
        return array
    widths = [(0, 0)] * array.ndim
    widths[axis] = (0, extra)
    return np.pad(array, widths)


def _channel_pad(c: Converter, k: int):
    """(before, after) if operator k is a PAD of zero channels only (a widening residual shortcut)."""
    ins, _ = c.io[k]
    if c.opcodes[k] != "PAD" or ins[1] not in c.consts or len(c.shapes[ins[0]]) != 4:
        return None
    p = c.consts[ins[1]].astype(np.int64)
    return None if p[[0, 1, 2]].any() else (int(p[3, 0]), int(p[3, 1]))


def _spatial_pad(c: Converter, k: int) -> bool:
    ins, _ = c.io[k]
    if c.opcodes[k] != "PAD" or ins[1] not in c.consts or len(c.shapes[ins[0]]) != 4:
        return False
    p = c.consts[ins[1]]
    return not p[[0, 3]].any()


def _paddable(c: Converter, k: int) -> bool:
    """Whether operator k's handler copes with widened channels (see Converter.pad_channels)."""
    op, (ins, _) = c.opcodes[k], c.io[k]
    if op == "CONV_2D":
        return ins[1] in c.consts and c.consts[ins[1]].shape[3] == c.shapes[ins[0]][3]  # not grouped
    if op == "DEPTHWISE_CONV_2D":
        return ins[1] in c.consts and c.consts[ins[1]].shape[3] == c.shapes[ins[0]][3]  # multiplier 1
    if op == "PAD":  # zero channels only (an identity 1x1 conv) or spatial only (a Pad, channels untouched)
        return _channel_pad(c, k) is not None or _spatial_pad(c, k)
    if op == "PRELU":
        alpha = c.consts.get(ins[1])
        return alpha is not None and all(d == 1 for d in alpha.shape[:-1])
    if op in ("ADD", "SUB", "MUL"):
        return all(t not in c.consts and c.shapes[t] == c.shapes[c.io[k][1][0]] for t in ins)
    return op in ("RELU", "RELU6", "TANH", "LOGISTIC", "MAX_POOL_2D", "AVERAGE_POOL_2D", "RESIZE_BILINEAR")


def _same_pads(in_hw, kernel, strides, dilations) -> list[int]:
    """TFLite SAME padding (extra pixel at the end) as ONNX pads [top, left, bottom, right]."""
    begin, end = [], []
    for size, k, s, d in zip(in_hw, kernel, strides, dilations):
        out = -(-size // s)
        total = max((out - 1) * s + (k - 1) * d + 1 - size, 0)
        begin.append(total // 2)
        end.append(total - total // 2)
    return begin + end


def _conv_pads(padding: int, in_hw, kernel, strides, dilations) -> list[int]:
    return _same_pads(in_hw, kernel, strides, dilations) if padding == Padding.SAME else [0, 0, 0, 0]


def op_conv_2d(c: Converter, op, depthwise: bool = False):
    (x, w, *rest), (y,) = _io(op)
    bias = rest[0] if rest and rest[0] >= 0 else None
    o = c.options(op, tflite.DepthwiseConv2DOptions if depthwise else tflite.Conv2DOptions)
    n, h, wd, cin = c.shapes[x]
    cout = c.shapes[y][3]
    if w not in c.consts:
        raise NotImplementedError("convolution with non-constant weights")
    weights = c.consts[w].astype(np.float32)
    kernel = weights.shape[1:3]
    if depthwise:  # [1, KH, KW, Cin*M] -> [Cin*M, 1, KH, KW], one group per input channel
        weights = fit(weights[0].transpose(2, 0, 1)[:, None], 0, cout)
        group = cin
    else:  # [O, KH, KW, I] -> [O, I, KH, KW]; I < Cin means a grouped convolution
        group = c.real_channels.get(x, cin) // weights.shape[3]
        weights = fit(fit(weights.transpose(0, 3, 1, 2), 0, cout), 1, cin // group)
    strides = [o.StrideH(), o.StrideW()]
    dilations = [o.DilationHFactor(), o.DilationWFactor()]
    hint = c.name_of(y)
    perm = c.home(x)
    channel_pos = perm.index(3) if 3 in perm else -1
    if tuple(kernel) == (1, 1) and strides == [1, 1] and group == 1 and perm != NCHW and channel_pos >= len(perm) - 2:
        # A 1x1 convolution is a matrix product over channels; on values that are not NCHW already
        # (the blendshape MLP-Mixer's token / channel mixing) a Gemm / MatMul in place avoids transposes.
        w2 = weights[:, :, 0, 0]  # [O, I]
        plane = tuple(a for a in perm if c.shapes[x][a] != 1 or a == 3)
        if len(plane) == 2:  # one spatial axis and the channels: a 2-D Gemm
            inputs = [c.get(x, plane), c.initializer(w2, hint + "_w")]
            if plane[0] == 3:
                inputs.reverse()
            if bias is not None:
                b = c.consts[bias].astype(np.float32)
                inputs.append(c.initializer(b if plane[1] == 3 else b.reshape(-1, 1), hint + "_b"))
            out = c.node("Gemm", inputs, hint, transB=int(plane[1] == 3))[0]
            c.set(y, c.activation(out, o.FusedActivationFunction(), hint), plane)
            return
        src = c.get(x, perm)
        if channel_pos == len(perm) - 1:
            out = c.node("MatMul", [src, c.initializer(w2.T, hint + "_w")], hint + "_mm")[0]
            bias_shape = (-1,)
        else:
            out = c.node("MatMul", [c.initializer(w2, hint + "_w"), src], hint + "_mm")[0]
            bias_shape = (-1, 1)
        if bias is not None:
            b = c.initializer(c.consts[bias].astype(np.float32).reshape(bias_shape), hint + "_b")
            out = c.node("Add", [out, b], hint)[0]
        c.set(y, c.activation(out, o.FusedActivationFunction(), hint), perm)
        return
    inputs = [c.get(x, NCHW), c.initializer(weights, hint + "_w")]
    if bias is not None:
        inputs.append(c.initializer(fit(c.consts[bias].astype(np.float32).reshape(-1), 0, cout), hint + "_b"))
    out = c.node("Conv", inputs, hint, kernel_shape=list(kernel), strides=strides, dilations=dilations,
                 pads=_conv_pads(o.Padding(), (h, wd), kernel, strides, dilations), group=group)[0]
    c.set(y, c.activation(out, o.FusedActivationFunction(), hint), NCHW)


def op_depthwise_conv_2d(c: Converter, op):
    op_conv_2d(c, op, depthwise=True)


def _pool(onnx_type: str):
    def handler(c: Converter, op):
        (x,), (y,) = _io(op)
        o = c.options(op, tflite.Pool2DOptions)
        kernel, strides = [o.FilterHeight(), o.FilterWidth()], [o.StrideH(), o.StrideW()]
        extra = {"count_include_pad": 0} if onnx_type == "AveragePool" else {}
        hint = c.name_of(y)
        out = c.node(onnx_type, [c.get(x, NCHW)], hint, kernel_shape=kernel, strides=strides,
                     pads=_conv_pads(o.Padding(), c.shapes[x][1:3], kernel, strides, [1, 1]), **extra)[0]
        c.set(y, c.activation(out, o.FusedActivationFunction(), hint), NCHW)
    return handler


def _binary(onnx_type: str, options_cls=None):
    """Elementwise op with TFLite (numpy) broadcasting, computed in the layout of its main operand."""
    def handler(c: Converter, op):
        (a, b), (y,) = _io(op)
        rank = len(c.shapes[y])
        # the output takes the layout of a full-rank non-constant input (preferring a non-TFLite one, e.g.
        # NCHW from a convolution) when that layout can hold the broadcast output
        layouts = [c.home(i) for i in (a, b) if i not in c.consts and len(c.shapes[i]) == rank]
        layouts = [p for p in layouts if covers(p, c.shapes[y])]
        perm = next((p for p in layouts if p != identity(rank)), layouts[0] if layouts else identity(rank))
        hint = c.name_of(y)
        ins = [c.broadcast_operand(i, perm, rank) for i in (a, b)]
        if onnx_type == "SquaredDifference":
            diff = c.node("Sub", ins, hint + "_diff")[0]
            out = c.node("Mul", [diff, diff], hint)[0]
        else:
            out = c.node(onnx_type, ins, hint)[0]
        if options_cls is not None:
            out = c.activation(out, c.options(op, options_cls).FusedActivationFunction(), hint)
        c.set(y, out, perm)
    return handler


def _unary(*onnx_types: str):
    """Layout-agnostic elementwise op (a chain of single-input ONNX ops)."""
    def handler(c: Converter, op):
        (x,), (y,) = _io(op)
        perm = c.home(x)
        out = c.get(x, perm)
        for t in onnx_types:
            out = c.node(t, [out], c.name_of(y))[0]
        c.set(y, out, perm)
    return handler


def op_relu6(c: Converter, op):
    (x,), (y,) = _io(op)
    c.set(y, c.activation(c.get(x), Act.RELU6, c.name_of(y)), c.home(x))


def op_prelu(c: Converter, op):
    """PRELU. With ``c.nchwc`` and a per-channel alpha on an NCHW value it becomes
    ``y + (1 - alpha) * relu(-y)`` built from two 1x1 depthwise Convs, a Relu and an Add: all ops that
    onnxruntime's NCHWc transformer keeps in blocked layout (it has no NCHWc PRelu, so a PRelu costs a
    reorder to NCHW and back, which doubled the landmark model's run time)."""
    (x, alpha), (y,) = _io(op)
    perm, rank = c.home(x), len(c.shapes[x])
    hint = c.name_of(y)
    slope = c.consts.get(alpha)
    channels = c.shapes[x][-1]
    per_channel = (slope is not None and all(d == 1 for d in slope.shape[:-1])
                   and slope.size in (1, c.real_channels.get(x, channels)))
    if c.nchwc and perm == NCHW and per_channel:
        a = slope.reshape(-1).astype(np.float32)
        a = fit(a, 0, channels) if a.size > 1 else np.broadcast_to(a, (channels,))
        ones = c.initializer(-np.ones((channels, 1, 1, 1), np.float32), hint + "_neg_w")
        scale = c.initializer((1.0 - a).reshape(channels, 1, 1, 1), hint + "_scale_w")
        src = c.get(x, perm)
        neg = c.node("Conv", [src, ones], hint + "_neg", kernel_shape=[1, 1], group=channels)[0]
        neg = c.node("Relu", [neg], hint + "_neg_relu")[0]
        scaled = c.node("Conv", [neg, scale], hint + "_scaled", kernel_shape=[1, 1], group=channels)[0]
        c.set(y, c.node("Add", [scaled, src], hint)[0], perm)
        return
    out = c.node("PRelu", [c.get(x, perm), c.broadcast_operand(alpha, perm, rank)], hint)[0]
    c.set(y, out, perm)


def op_pad(c: Converter, op):
    (x, pads, *rest), (y,) = _io(op)
    perm = c.home(x)
    users = c.users.get(y, [])
    if len(perm) == 4 and users and all(u >= 0 and c.opcodes[u] in ("CONV_2D", "DEPTHWISE_CONV_2D") for u in users):
        perm = NCHW  # padding that only feeds convolutions: in their layout, so onnxruntime folds it into them
    p = c.consts[pads].astype(np.int64)
    if not covers(perm, c.shapes[y]):
        perm = identity(len(c.shapes[x]))
    value = float(c.consts[rest[0]].reshape(())) if rest and rest[0] >= 0 else 0.0
    hint = c.name_of(y)
    if c.nchwc and perm == NCHW and value == 0.0 and not p[[0, 1, 2]].any():
        # Zero channels appended/prepended (residual blocks that widen): a 1x1 Conv with an identity
        # block keeps onnxruntime's NCHWc layout (and fuses into the following Add) where a Pad breaks it.
        real = c.real_channels.get(x, c.shapes[x][3])
        eye = np.zeros((c.shapes[y][3], c.shapes[x][3], 1, 1), np.float32)
        eye[int(p[3, 0]) + np.arange(real), np.arange(real)] = 1.0
        out = c.node("Conv", [c.get(x, perm), c.initializer(eye, hint + "_w")], hint, kernel_shape=[1, 1])[0]
        c.set(y, out, perm)
        return
    if (x in c.real_channels or y in c.real_channels) and (perm != NCHW or p[3].any()):
        raise AssertionError("widened channels reached a channel Pad")  # see _paddable
    onnx_pads = [int(p[a, 0]) for a in perm] + [int(p[a, 1]) for a in perm]
    inputs = [c.get(x, perm), c.const_int64(onnx_pads, c.name_of(y) + "_pads")]
    if rest and rest[0] >= 0:  # PADV2 constant value
        inputs.append(c.initializer(c.consts[rest[0]].astype(np.float32).reshape(()), c.name_of(y) + "_value"))
    c.set(y, c.node("Pad", inputs, c.name_of(y), mode="constant")[0], perm)


def op_reshape(c: Converter, op):
    ins, (y,) = _io(op)
    x = ins[0]
    shape = c.shapes[y]
    src = c.get(x, identity(len(c.shapes[x])))
    out = c.node("Reshape", [src, c.const_int64(shape, c.name_of(y) + "_shape")], c.name_of(y))[0]
    c.set(y, out, identity(len(shape)))


def op_concatenation(c: Converter, op):
    ins, (y,) = _io(op)
    o = c.options(op, tflite.ConcatenationOptions)
    rank = len(c.shapes[y])
    axis = o.Axis() % rank
    dynamic = [i for i in ins if i not in c.consts]
    perm = c.home(dynamic[0]) if dynamic else identity(rank)
    if axis not in perm or not covers(perm, c.shapes[y]):
        perm = identity(rank)
    hint = c.name_of(y)
    out = c.node("Concat", [c.get(i, perm) for i in ins], hint, axis=perm.index(axis))[0]
    c.set(y, c.activation(out, o.FusedActivationFunction(), hint), perm)


def _reduced_perm(perm, reduced_axes) -> tuple[int, ...]:
    """Layout of a tensor after the TFLite axes ``reduced_axes`` were removed from a value in ``perm``."""
    return tuple(a - sum(r < a for r in reduced_axes) for a in perm if a not in reduced_axes)


def _reduce(onnx_type: str):
    def handler(c: Converter, op):
        (x, axes_idx), (y,) = _io(op)
        keep = c.options(op, tflite.ReducerOptions).KeepDims()
        rank = len(c.shapes[x])
        axes = sorted({int(a) % rank for a in np.atleast_1d(c.consts[axes_idx])})
        perm = c.home(x)
        onnx_axes = sorted(perm.index(a) for a in axes if a in perm)  # left-out axes have size 1
        hint = c.name_of(y)
        if not onnx_axes:
            out = c.node("Identity", [c.get(x, perm)], hint)[0]
        elif onnx_type == "ReduceSum":  # axes is an input since opset 13
            out = c.node(onnx_type, [c.get(x, perm), c.const_int64(onnx_axes, hint + "_axes")], hint,
                         keepdims=int(keep))[0]
        else:
            out = c.node(onnx_type, [c.get(x, perm)], hint, axes=onnx_axes, keepdims=int(keep))[0]
        c.set(y, out, perm if keep else _reduced_perm(perm, axes))
    return handler


def op_transpose(c: Converter, op):
    """Pure relabelling: the ONNX value stays as it is, only its recorded layout changes."""
    (x, perm_idx), (y,) = _io(op)
    tfl_perm = [int(v) for v in c.consts[perm_idx]]
    inv = inverse(tfl_perm)
    src_perm = c.home(x)
    c.set(y, c.get(x, src_perm), tuple(inv[a] for a in src_perm))


def op_strided_slice(c: Converter, op):
    (x, b_idx, e_idx, s_idx), (y,) = _io(op)
    o = c.options(op, tflite.StridedSliceOptions)
    if o.EllipsisMask() or o.NewAxisMask():
        raise NotImplementedError("STRIDED_SLICE with ellipsis_mask / new_axis_mask")
    shape = c.shapes[x]
    begin, end, strides = (c.consts[i].astype(np.int64) for i in (b_idx, e_idx, s_idx))
    cuts, shrink = [], []  # (TFLite axis, start, stop, step) of the axes really sliced
    for a, size in enumerate(shape):
        b, e, s = int(begin[a]), int(end[a]), int(strides[a])
        if o.Offset():
            e = b + e
        if o.ShrinkAxisMask() >> a & 1:
            b = b + size if b < 0 else b
            start, stop, step = b, b + 1, 1
            shrink.append(a)
        else:
            start, stop, step = slice(None if o.BeginMask() >> a & 1 else b,
                                      None if o.EndMask() >> a & 1 else e, s).indices(size)
            if step < 0 and stop < 0:
                stop = -size - 1  # "before index 0" in ONNX's negative-index convention
        if (start, stop, step) != (0, size, 1):
            cuts.append((a, start, stop, step))
    perm = c.home(x)
    if any(a not in perm for a, *_ in cuts):
        perm = identity(len(shape))
    hint = c.name_of(y)
    out = c.get(x, perm)
    if cuts:
        starts, ends, axes, steps = ([cut[i] for cut in cuts] for i in (1, 2, 0, 3))
        out = c.node("Slice", [out, c.const_int64(starts, hint + "_starts"), c.const_int64(ends, hint + "_ends"),
                               c.const_int64([perm.index(a) for a in axes], hint + "_axes"),
                               c.const_int64(steps, hint + "_steps")], hint)[0]
    squeeze = sorted(perm.index(a) for a in shrink if a in perm)
    if squeeze:
        out = c.node("Squeeze", [out, c.const_int64(squeeze, hint + "_sq")], hint)[0]
    elif not cuts:
        out = c.node("Identity", [out], hint)[0]
    c.set(y, out, _reduced_perm(perm, shrink) if shrink else perm)


def op_depth_to_space(c: Converter, op):
    (x,), (y,) = _io(op)
    block = c.options(op, tflite.DepthToSpaceOptions).BlockSize()
    # TF's NHWC depth layout (block_row, block_col, channel) is ONNX's "DCR" mode.
    c.set(y, c.node("DepthToSpace", [c.get(x, NCHW)], c.name_of(y), blocksize=block, mode="DCR")[0], NCHW)


def op_space_to_depth(c: Converter, op):
    (x,), (y,) = _io(op)
    block = c.options(op, tflite.SpaceToDepthOptions).BlockSize()
    c.set(y, c.node("SpaceToDepth", [c.get(x, NCHW)], c.name_of(y), blocksize=block)[0], NCHW)


def op_resize_bilinear(c: Converter, op):
    (x, size_idx), (y,) = _io(op)
    o = c.options(op, tflite.ResizeBilinearOptions)
    if o.AlignCorners():
        mode = "align_corners"
    elif o.HalfPixelCenters():
        mode = "half_pixel"
    else:
        mode = "asymmetric"
    n, _, _, ch = c.shapes[x]
    oh, ow = (int(v) for v in c.consts[size_idx])
    hint = c.name_of(y)
    out = c.node("Resize", [c.get(x, NCHW), "", "", c.const_int64([n, ch, oh, ow], hint + "_sizes")], hint,
                 mode="linear", coordinate_transformation_mode=mode)[0]
    c.set(y, out, NCHW)


def op_dequantize(c: Converter, op):
    (x,), (y,) = _io(op)
    if x not in c.consts:
        if c.tensors[x].Type() != TensorType.FLOAT16:
            raise NotImplementedError("DEQUANTIZE of a non-constant quantized tensor")
        perm = c.home(x)
        c.set(y, c.node("Cast", [c.get(x, perm)], c.name_of(y), to=TensorProto.FLOAT)[0], perm)
        return
    value = c.consts[x]
    q = c.tensors[x].Quantization()
    if value.dtype != np.float16 and q is not None and q.ScaleLength():
        scale, zero = q.ScaleAsNumpy().astype(np.float32), q.ZeroPointAsNumpy().astype(np.float32)
        bshape = [1] * value.ndim
        if scale.size > 1:
            bshape[q.QuantizedDimension()] = -1
        value = (value.astype(np.float32) - zero.reshape(bshape)) * scale.reshape(bshape)
    c.consts[y] = value.astype(np.float32)


def op_densify(c: Converter, op):
    (x,), (y,) = _io(op)
    c.consts[y] = c.consts[x]  # already expanded when the constant was read


# ---------------------------------------------------------------------- fusions (multi-op TFLite patterns)
def _only_user(c: Converter, tensor: int, opcode: str):
    users = c.users.get(tensor, [])
    if len(users) == 1 and users[0] >= 0 and c.opcodes[users[0]] == opcode:
        return users[0]
    return None


def _no_activation(c: Converter, k: int, cls) -> bool:
    return c.options(c.graph.Operators(k), cls).FusedActivationFunction() == Act.NONE


def match_layer_norm(c: Converter, k: int):
    """TF's layer normalisation (no beta) as TFLite spells it, over the last axis::

        m = MEAN(x); v = MEAN(SQUARED_DIFFERENCE(x, m)); s = RSQRT(v + eps) * gamma
        y = x * s + NEG(m) * s

    becomes one ONNX LayerNormalization (ten small ops less per layer in the blendshape MLP-Mixer)."""
    if c.opcodes[k] != "MEAN":
        return None
    (x, axes), (mean,) = c.io[k]
    rank = len(c.shapes[x])

    def last_axis_mean(j):
        ax = c.consts.get(c.io[j][0][1])
        return (ax is not None and [int(a) % rank for a in np.atleast_1d(ax)] == [rank - 1]
                and c.options(c.graph.Operators(j), tflite.ReducerOptions).KeepDims())

    if not last_axis_mean(k):
        return None
    users = c.users.get(mean, [])
    kinds = {c.opcodes[u]: u for u in users if u >= 0}
    if len(users) != 2 or set(kinds) != {"NEG", "SQUARED_DIFFERENCE"}:
        return None
    neg, sqd = kinds["NEG"], kinds["SQUARED_DIFFERENCE"]
    if sorted(c.io[sqd][0]) != sorted([x, mean]):
        return None
    var = _only_user(c, c.io[sqd][1][0], "MEAN")
    if var is None or not last_axis_mean(var):
        return None
    add_eps = _only_user(c, c.io[var][1][0], "ADD")
    if add_eps is None or not _no_activation(c, add_eps, tflite.AddOptions):
        return None
    eps = [c.consts[t] for t in c.io[add_eps][0] if t in c.consts]
    if len(eps) != 1 or eps[0].size != 1:
        return None
    rsqrt = _only_user(c, c.io[add_eps][1][0], "RSQRT")
    mul_gamma = None if rsqrt is None else _only_user(c, c.io[rsqrt][1][0], "MUL")
    if mul_gamma is None or not _no_activation(c, mul_gamma, tflite.MulOptions):
        return None
    gamma = [c.consts[t] for t in c.io[mul_gamma][0] if t in c.consts]
    channels = c.shapes[x][-1]
    if len(gamma) != 1 or gamma[0].size != channels or gamma[0].shape[-1] != channels:
        return None
    scale = c.io[mul_gamma][1][0]
    muls = c.users.get(scale, [])
    if len(muls) != 2 or any(u < 0 or c.opcodes[u] != "MUL" or not _no_activation(c, u, tflite.MulOptions)
                             for u in muls):
        return None
    if sorted(t for u in muls for t in c.io[u][0] if t != scale) != sorted([x, c.io[neg][1][0]]):
        return None
    add = _only_user(c, c.io[muls[0]][1][0], "ADD")
    if (add is None or add != _only_user(c, c.io[muls[1]][1][0], "ADD")
            or not _no_activation(c, add, tflite.AddOptions)):
        return None
    if any(len(c.users.get(c.io[j][1][0], [])) != 1 for j in (neg, var, add_eps, rsqrt)):
        return None
    y = c.io[add][1][0]

    def emit():
        perm = c.home(x)
        if perm[-1] != rank - 1:
            perm = identity(rank)
        hint = c.name_of(y)
        g = c.initializer(gamma[0].reshape(channels).astype(np.float32), hint + "_gamma")
        out = c.node("LayerNormalization", [c.get(x, perm), g], hint, axis=-1, epsilon=float(eps[0].reshape(())))[0]
        c.set(y, out, perm)

    return {k, neg, sqd, var, add_eps, rsqrt, mul_gamma, *muls, add}, emit


FUSIONS = [match_layer_norm]
FOLDABLE = {"DEQUANTIZE", "DENSIFY"}
CHANNEL_BLOCK = 16  # onnxruntime's NCHWc block on AVX-512 (8 on AVX2 divides it)

OPS = {
    # the ops of the five face models (checked against LiteRT by tests/test_model_conversion.py)
    "CONV_2D": op_conv_2d,
    "DEPTHWISE_CONV_2D": op_depthwise_conv_2d,
    "MAX_POOL_2D": _pool("MaxPool"),
    "ADD": _binary("Add", tflite.AddOptions),
    "SUB": _binary("Sub", tflite.SubOptions),
    "MUL": _binary("Mul", tflite.MulOptions),
    "DIV": _binary("Div", tflite.DivOptions),
    "SQUARED_DIFFERENCE": _binary("SquaredDifference"),
    "NEG": _unary("Neg"),
    "RELU": _unary("Relu"),
    "LOGISTIC": _unary("Sigmoid"),
    "SQRT": _unary("Sqrt"),
    "RSQRT": _unary("Sqrt", "Reciprocal"),
    "PRELU": op_prelu,
    "PAD": op_pad,
    "RESHAPE": op_reshape,
    "CONCATENATION": op_concatenation,
    "MEAN": _reduce("ReduceMean"),
    "SUM": _reduce("ReduceSum"),
    "TRANSPOSE": op_transpose,
    "STRIDED_SLICE": op_strided_slice,
    "DEPTH_TO_SPACE": op_depth_to_space,
    "RESIZE_BILINEAR": op_resize_bilinear,
    "DEQUANTIZE": op_dequantize,
    "DENSIFY": op_densify,
    # one-to-one extras through the same handlers (no model here uses them)
    "AVERAGE_POOL_2D": _pool("AveragePool"),
    "MAXIMUM": _binary("Max"),
    "MINIMUM": _binary("Min"),
    "RELU6": op_relu6,
    "TANH": _unary("Tanh"),
    "EXP": _unary("Exp"),
    "ABS": _unary("Abs"),
    "HARD_SWISH": _unary("HardSwish"),
    "PADV2": op_pad,
    "REDUCE_MAX": _reduce("ReduceMax"),
    "SPACE_TO_DEPTH": op_space_to_depth,
}


# ---------------------------------------------------------------------- public API
def convert_bytes(data: bytes, nchwc: bool = True) -> onnx.ModelProto:
    return Converter(data, nchwc=nchwc).convert()


def convert(tflite_path, onnx_path, *, nchwc: bool = True) -> None:
    """Convert ``tflite_path`` to an ONNX model at ``onnx_path`` (opset 17, IR 8, same I/O names and shapes).

    ``nchwc=False`` skips the lowerings for onnxruntime's x86 NCHWc kernels (PRelu as depthwise 1x1
    convs, channel pads as identity convs, widened channels): a plainer graph, faster where those kernels
    do not run (measured with graph optimisation below ORT_ENABLE_ALL), 2x slower for the landmark model
    where they do."""
    model = convert_bytes(Path(tflite_path).read_bytes(), nchwc=nchwc)
    Path(onnx_path).parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(onnx_path))


def convert_all() -> None:
    """Rebuild models/ the project's way (training/build_models.py: the five face models converted here,
    the other bundled models and models/manifest.json, whose hashes the run-time loader checks)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import build_models

    build_models.build()


# ---------------------------------------------------------------------- benchmark
def _median_ms(fn, runs: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _single_thread_session(ort, path: Path):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def bench(stems=FACE_MODELS, runs: int = 100) -> list[tuple[str, float, float]]:
    """Median single-thread latency (ms) of each converted model in onnxruntime (CPU provider, default
    graph optimisations) vs the TFLite in LiteRT (its default XNNPACK delegate), on the same input."""
    import tempfile

    import onnxruntime as ort
    from ai_edge_litert.interpreter import Interpreter

    rows = []
    rng = np.random.default_rng(0)
    for stem in stems:
        src = SOURCES / f"{stem}.tflite"
        with tempfile.TemporaryDirectory(prefix="mimic_bench_") as tmp:
            dst = Path(tmp) / f"{stem}.onnx"
            convert(src, dst)  # what the converter produces now (models/ is left alone)
            sess = _single_thread_session(ort, dst)
        interp = Interpreter(model_path=str(src), num_threads=1)
        interp.allocate_tensors()
        detail = interp.get_input_details()[0]
        x = rng.uniform(0, 1, detail["shape"]).astype(np.float32)
        feed = {sess.get_inputs()[0].name: x}

        def run_tfl():
            interp.set_tensor(detail["index"], x)
            interp.invoke()

        ort_ms = _median_ms(lambda: sess.run(None, feed), runs)
        tfl_ms = _median_ms(run_tfl, runs)
        rows.append((stem, ort_ms, tfl_ms))
    print(f"{'model':34s} {'onnxruntime ms':>15s} {'litert ms':>10s}")
    for stem, o, t in rows:
        print(f"{stem:34s} {o:15.3f} {t:10.3f}")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input", nargs="?", help="TFLite model")
    parser.add_argument("output", nargs="?", help="ONNX model to write")
    parser.add_argument("--all", action="store_true", help="rebuild models/ (runs training/build_models.py)")
    parser.add_argument("--bench", action="store_true", help="time ONNX vs TFLite single-threaded")
    parser.add_argument("--runs", type=int, default=100)
    args = parser.parse_args(argv)
    if args.input and args.output:
        convert(args.input, args.output)
    elif args.input or not (args.all or args.bench):
        parser.error("give IN.tflite OUT.onnx, --all or --bench")
    if args.all:
        convert_all()
    if args.bench:
        bench(runs=args.runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
