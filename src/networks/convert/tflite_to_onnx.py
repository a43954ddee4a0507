#!/usr/bin/env python3
"""Converts a float TFLite graph (MediaPipe's BlazeFace and FaceMesh) to ONNX, without TensorFlow.

Reads the flatbuffer with the PyPI `tflite` package and writes an opset-13 ONNX graph with the `onnx`
package. Why not tflite2onnx or tract-tflite: see docs/architecture.md (networks row).
- fp16 weights behind DEQUANTIZE are folded into fp32 constants;
- the graph runs NCHW inside: one Transpose after the NHWC input and one before each 4-D output,
  so the ONNX interface keeps the TFLite shapes exactly;
- fused activations become separate Relu/Clip nodes, so the linearisation (linearize_onnx.py) sees them;
- SAME padding is made explicit (TFLite's rule: pad_before = total // 2).
Unsupported ops or options raise an error naming the op, never a silent approximation.

Usage: tflite_to_onnx.py IN.tflite OUT.onnx
"""
import sys

import numpy as np
import onnx
import tflite
from onnx import TensorProto, helper, numpy_helper

OPNAMES = {v: k for k, v in tflite.BuiltinOperator.__dict__.items() if not k.startswith("_")}
DTYPES = {
    tflite.TensorType.FLOAT32: np.float32,
    tflite.TensorType.FLOAT16: np.float16,
    tflite.TensorType.INT32: np.int32,
    tflite.TensorType.INT64: np.int64,
    tflite.TensorType.UINT8: np.uint8,
    tflite.TensorType.INT8: np.int8,
}
NHWC_TO_NCHW = [0, 3, 1, 2]
NCHW_TO_NHWC = [0, 2, 3, 1]


class ConversionError(Exception):
    pass


class Converter:
    def __init__(self, path):
        buf = open(path, "rb").read()
        self.model = tflite.Model.GetRootAsModel(buf, 0)
        if self.model.SubgraphsLength() != 1:
            raise ConversionError(f"{path}: expected one subgraph, found {self.model.SubgraphsLength()}")
        self.g = self.model.Subgraphs(0)
        self.nodes = []
        self.inits = []
        # tflite tensor index -> ("const", ndarray) | ("nchw", onnx name) | ("plain", onnx name)
        self.vals = {}
        self.counter = 0

    def fresh(self, stem):
        self.counter += 1
        return f"{stem}_{self.counter}"

    def shape(self, t):
        T = self.g.Tensors(t)
        return [int(d) for d in T.ShapeAsNumpy()] if T.ShapeLength() else []

    def const_of(self, t):
        T = self.g.Tensors(t)
        data = self.model.Buffers(T.Buffer()).DataAsNumpy()
        if isinstance(data, int) or len(data) == 0:
            return None
        if T.Type() not in DTYPES:
            raise ConversionError(f"tensor {T.Name()!r}: unsupported type {T.Type()}")
        arr = np.frombuffer(data.tobytes(), dtype=DTYPES[T.Type()]).reshape(self.shape(t))
        return arr

    def add_init(self, arr, stem):
        name = self.fresh(stem)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    def node(self, op, inputs, stem, **attrs):
        out = self.fresh(stem)
        self.nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    def value(self, t):
        if t not in self.vals:
            c = self.const_of(t)
            if c is None:
                raise ConversionError(f"tensor {t} ({self.g.Tensors(t).Name()!r}) is used before it is produced")
            self.vals[t] = ("const", c)
        return self.vals[t]

    def as_nchw(self, t):
        kind, v = self.value(t)
        if kind == "nchw":
            return v
        if kind == "plain" and len(self.shape(t)) == 4:
            return self.node("Transpose", [v], "to_nchw", perm=NHWC_TO_NCHW)
        raise ConversionError(f"tensor {t}: expected a 4-D activation, found {kind}")

    def as_plain(self, t):
        kind, v = self.value(t)
        if kind == "plain":
            return v
        if kind == "nchw":
            return self.node("Transpose", [v], "to_nhwc", perm=NCHW_TO_NHWC)
        return self.add_init(v.astype(np.float32) if v.dtype == np.float16 else v, "const")

    def activation(self, name, fused, what):
        if fused == tflite.ActivationFunctionType.NONE:
            return name
        if fused == tflite.ActivationFunctionType.RELU:
            return self.node("Relu", [name], "relu")
        if fused == tflite.ActivationFunctionType.RELU6:
            lo = self.add_init(np.array(0.0, np.float32), "clip_lo")
            hi = self.add_init(np.array(6.0, np.float32), "clip_hi")
            return self.node("Clip", [name, lo, hi], "relu6")
        raise ConversionError(f"{what}: unsupported fused activation {fused}")

    @staticmethod
    def same_pads(size, k, stride, dilation):
        out = -(-size // stride)
        eff = (k - 1) * dilation + 1
        total = max((out - 1) * stride + eff - size, 0)
        return total // 2, total - total // 2

    def pads_for(self, padding, in_shape, kh, kw, sh, sw, dh, dw):
        if padding == tflite.Padding.VALID:
            return [0, 0, 0, 0]
        if padding != tflite.Padding.SAME:
            raise ConversionError(f"unsupported padding {padding}")
        t, b = self.same_pads(in_shape[1], kh, sh, dh)
        l, r = self.same_pads(in_shape[2], kw, sw, dw)
        return [t, l, b, r]

    def options(self, op, cls):
        table = op.BuiltinOptions()
        o = cls()
        o.Init(table.Bytes, table.Pos)
        return o

    def set(self, op, kind, name):
        self.vals[op.Outputs(0)] = (kind, name)

    def convert_op(self, i, op):
        oc = self.model.OperatorCodes(op.OpcodeIndex())
        code = max(oc.BuiltinCode(), oc.DeprecatedBuiltinCode())
        name = OPNAMES.get(code, str(code))
        ins = [op.Inputs(j) for j in range(op.InputsLength())]
        what = f"op {i} ({name})"
        if name == "DEQUANTIZE":
            kind, v = self.value(ins[0])
            if kind != "const" or v.dtype != np.float16:
                raise ConversionError(f"{what}: only fp16 constant DEQUANTIZE is supported")
            self.vals[op.Outputs(0)] = ("const", v.astype(np.float32))
        elif name in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            x = self.as_nchw(ins[0])
            kind, w = self.value(ins[1])
            if kind != "const":
                raise ConversionError(f"{what}: weights must be constant")
            w = w.astype(np.float32)
            in_shape = self.shape(ins[0])
            if name == "CONV_2D":
                o = self.options(op, tflite.Conv2DOptions)
                wk = w.transpose(0, 3, 1, 2)  # OHWI -> OIHW
                group = 1
            else:
                o = self.options(op, tflite.DepthwiseConv2DOptions)
                cin = in_shape[3]
                if w.shape[3] != cin * o.DepthMultiplier():
                    raise ConversionError(f"{what}: depthwise weight shape {w.shape} vs {cin} channels")
                wk = w.transpose(3, 0, 1, 2)  # 1HWC -> C1HW
                group = cin
            kh, kw = wk.shape[2], wk.shape[3]
            sh, sw = o.StrideH(), o.StrideW()
            dh, dw = o.DilationHFactor(), o.DilationWFactor()
            inputs = [x, self.add_init(wk, "w")]
            if len(ins) > 2 and ins[2] >= 0:
                kind, b = self.value(ins[2])
                if kind != "const":
                    raise ConversionError(f"{what}: bias must be constant")
                inputs.append(self.add_init(b.astype(np.float32), "b"))
            y = self.node(
                "Conv", inputs, "conv", kernel_shape=[kh, kw], strides=[sh, sw], dilations=[dh, dw],
                pads=self.pads_for(o.Padding(), in_shape, kh, kw, sh, sw, dh, dw), group=group,
            )
            self.set(op, "nchw", self.activation(y, o.FusedActivationFunction(), what))
        elif name == "PRELU":
            x = self.as_nchw(ins[0])
            kind, a = self.value(ins[1])
            if kind != "const":
                raise ConversionError(f"{what}: slope must be constant")
            a = a.astype(np.float32).reshape(-1)
            self.set(op, "nchw", self.node("PRelu", [x, self.add_init(a.reshape(-1, 1, 1), "slope")], "prelu"))
        elif name == "RELU":
            kind, _ = self.value(ins[0])
            x = self.as_nchw(ins[0]) if kind == "nchw" else self.as_plain(ins[0])
            self.set(op, kind, self.node("Relu", [x], "relu"))
        elif name == "ADD":
            o = self.options(op, tflite.AddOptions)
            kinds = [self.value(t)[0] for t in ins]
            if "const" in kinds or kinds[0] != kinds[1]:
                raise ConversionError(f"{what}: only the sum of two activations in one layout is supported")
            y = self.node("Add", [self.value(t)[1] for t in ins], "add")
            self.set(op, kinds[0], self.activation(y, o.FusedActivationFunction(), what))
        elif name == "MAX_POOL_2D":
            o = self.options(op, tflite.Pool2DOptions)
            x = self.as_nchw(ins[0])
            kh, kw, sh, sw = o.FilterHeight(), o.FilterWidth(), o.StrideH(), o.StrideW()
            pads = self.pads_for(o.Padding(), self.shape(ins[0]), kh, kw, sh, sw, 1, 1)
            y = self.node("MaxPool", [x], "maxpool", kernel_shape=[kh, kw], strides=[sh, sw], pads=pads)
            self.set(op, "nchw", self.activation(y, o.FusedActivationFunction(), what))
        elif name == "PAD":
            kind, p = self.value(ins[1])
            if kind != "const":
                raise ConversionError(f"{what}: paddings must be constant")
            p = p.astype(np.int64)
            if self.value(ins[0])[0] == "nchw":
                x = self.as_nchw(ins[0])
                p = p[NHWC_TO_NCHW]
                kind_out = "nchw"
            else:
                x = self.as_plain(ins[0])
                kind_out = "plain"
            pads = np.concatenate([p[:, 0], p[:, 1]])
            self.set(op, kind_out, self.node("Pad", [x, self.add_init(pads, "pads")], "pad", mode="constant"))
        elif name == "RESHAPE":
            x = self.as_plain(ins[0])
            out_shape = self.shape(op.Outputs(0))
            shape = self.add_init(np.array(out_shape, np.int64), "shape")
            self.set(op, "plain", self.node("Reshape", [x, shape], "reshape"))
        elif name == "CONCATENATION":
            o = self.options(op, tflite.ConcatenationOptions)
            rank = len(self.shape(ins[0]))
            axis = o.Axis() % rank
            if all(self.value(t)[0] == "nchw" for t in ins):
                xs = [self.as_nchw(t) for t in ins]
                axis = NHWC_TO_NCHW.index(axis)
                kind_out = "nchw"
            else:
                xs = [self.as_plain(t) for t in ins]
                kind_out = "plain"
            y = self.node("Concat", xs, "concat", axis=axis)
            self.set(op, kind_out, self.activation(y, o.FusedActivationFunction(), what))
        else:
            raise ConversionError(f"{what}: unsupported TFLite op")

    def run(self):
        if self.g.InputsLength() != 1:
            raise ConversionError("expected exactly one graph input")
        t_in = self.g.Inputs(0)
        in_shape = self.shape(t_in)
        if self.g.Tensors(t_in).Type() != tflite.TensorType.FLOAT32:
            raise ConversionError("expected a float32 input")
        self.vals[t_in] = ("plain", "image")
        for i in range(self.g.OperatorsLength()):
            self.convert_op(i, self.g.Operators(i))
        outputs = []
        for j in range(self.g.OutputsLength()):
            t = self.g.Outputs(j)
            name = self.g.Tensors(t).Name().decode()
            y = self.as_plain(t)
            self.nodes.append(helper.make_node("Identity", [y], [name], name=f"out_{name}"))
            outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, self.shape(t)))
        graph = helper.make_graph(
            self.nodes, "converted", [helper.make_tensor_value_info("image", TensorProto.FLOAT, in_shape)],
            outputs, self.inits,
        )
        m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="facesolve")
        m.ir_version = 8
        onnx.checker.check_model(m, full_check=True)
        return m


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    try:
        m = Converter(sys.argv[1]).run()
    except ConversionError as e:
        sys.exit(f"{sys.argv[1]}: {e}")
    onnx.save(m, sys.argv[2])
    ops = {}
    for n in m.graph.node:
        ops[n.op_type] = ops.get(n.op_type, 0) + 1
    print(f"{sys.argv[2]}: {len(m.graph.node)} nodes {dict(sorted(ops.items()))}")


if __name__ == "__main__":
    main()
