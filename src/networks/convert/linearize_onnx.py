#!/usr/bin/env python3
"""Forward-mode linearisation of an ONNX graph: y = N(x) becomes (y, dY) = (N(x), dN/dx . T).

The output graph takes `image` [1, ...] and `tangents` [P, ...] (P symbolic) and returns every output
of N plus `d_<output>` [P, ...]: the exact directional derivative along each tangent image.
Each op emits its primal and its tangent; nonlinearities use masks computed from the primal once
(batch 1) and broadcast over the P tangents:
- Conv: the same convolution on the tangent, without bias;
- PRelu: T * where(x > 0, 1, slope); Relu: T * (x > 0); Clip: T * (lo < x < hi);
- MaxPool (kernel == stride, no padding): mask = (x == upsampled max), the tangent is
  AveragePool(T * mask) / AveragePool(mask), i.e. the mean tangent over tied maxima;
- Add, Pad (constant zero), Transpose, Reshape (batch kept), Concat, Identity: linear.
Ops outside this list raise an error naming the op; the primal graph is untouched.

Usage: linearize_onnx.py IN.onnx OUT.onnx
"""
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper, shape_inference


class LinearizeError(Exception):
    pass


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    m = onnx.load(sys.argv[1])
    try:
        out = linearize(m)
    except LinearizeError as e:
        sys.exit(f"{sys.argv[1]}: {e}")
    onnx.save(out, sys.argv[2])
    print(f"{sys.argv[2]}: {len(out.graph.node)} nodes")


def linearize(m):
    m = shape_inference.infer_shapes(m, strict_mode=True)
    g = m.graph
    shapes = {}
    for vi in list(g.value_info) + list(g.input) + list(g.output):
        shapes[vi.name] = [d.dim_value for d in vi.type.tensor_type.shape.dim]
    consts = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    if len(g.input) != 1:
        raise LinearizeError("expected one graph input")
    x_name = g.input[0].name
    x_shape = shapes[x_name]
    if x_shape[0] != 1:
        raise LinearizeError(f"expected a batch-1 input, found {x_shape}")

    nodes = list(g.node)
    inits = list(g.initializer)
    counter = [0]

    def fresh(stem):
        counter[0] += 1
        return f"jvp_{stem}_{counter[0]}"

    def node(op, inputs, stem, **attrs):
        out = fresh(stem)
        nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    def const(arr, stem):
        name = fresh(stem)
        inits.append(numpy_helper.from_array(np.asarray(arr), name))
        return name

    one = const(np.array(1.0, np.float32), "one")
    tan = {x_name: "tangents"}  # primal name -> tangent name; absent = constant (zero tangent)

    for n in g.node:
        op = n.op_type
        ins = list(n.input)
        y = n.output[0]
        if len(n.output) != 1:
            raise LinearizeError(f"node {n.name} ({op}): more than one output")
        if not any(i in tan for i in ins):
            continue
        attrs = {a.name: helper.get_attribute_value(a) for a in n.attribute}
        if op in ("Identity", "Transpose"):
            tan[y] = node(op, [tan[ins[0]]], op.lower(), **attrs)
        elif op == "Conv":
            if any(i in tan for i in ins[1:]):
                raise LinearizeError(f"node {n.name}: Conv weights must be constant")
            tan[y] = node("Conv", [tan[ins[0]], ins[1]], "conv", **attrs)
        elif op == "PRelu":
            if ins[1] in tan:
                raise LinearizeError(f"node {n.name}: PRelu slope must be constant")
            zero = const(np.array(0.0, np.float32), "zero")
            pos = node("Greater", [ins[0], zero], "pos")
            gain = node("Where", [pos, one, ins[1]], "prelu_gain")
            tan[y] = node("Mul", [tan[ins[0]], gain], "prelu_t")
        elif op == "Relu":
            zero = const(np.array(0.0, np.float32), "zero")
            gain = node("Cast", [node("Greater", [ins[0], zero], "pos")], "relu_gain", to=TensorProto.FLOAT)
            tan[y] = node("Mul", [tan[ins[0]], gain], "relu_t")
        elif op == "Clip":
            if len(ins) != 3 or ins[1] not in consts or ins[2] not in consts:
                raise LinearizeError(f"node {n.name}: Clip needs constant bounds")
            inside = node("And", [node("Greater", [ins[0], ins[1]], "gt"), node("Less", [ins[0], ins[2]], "lt")], "in")
            tan[y] = node("Mul", [tan[ins[0]], node("Cast", [inside], "clip_gain", to=TensorProto.FLOAT)], "clip_t")
        elif op == "Add":
            ts = [tan[i] for i in ins if i in tan]
            tan[y] = ts[0] if len(ts) == 1 else node("Add", ts, "add")
        elif op == "Pad":
            if attrs.get("mode", b"constant") not in (b"constant", "constant"):
                raise LinearizeError(f"node {n.name}: only constant Pad is linear")
            if len(ins) > 2 and ins[2] and float(consts[ins[2]]) != 0.0:
                raise LinearizeError(f"node {n.name}: Pad with a non-zero constant is affine, not linear")
            tan[y] = node("Pad", [tan[ins[0]], ins[1]], "pad", **attrs)
        elif op == "Reshape":
            shape = consts.get(ins[1])
            if shape is None or shape[0] != 1 or shapes[ins[0]][0] != 1:
                raise LinearizeError(f"node {n.name}: Reshape must keep a leading batch of 1")
            batch_shape = shape.copy()
            batch_shape[0] = 0  # ONNX: copy the input's dimension, here P
            tan[y] = node("Reshape", [tan[ins[0]], const(batch_shape.astype(np.int64), "shape")], "reshape")
        elif op == "Concat":
            if attrs["axis"] % len(shapes[y]) == 0:
                raise LinearizeError(f"node {n.name}: Concat along the batch axis")
            if not all(i in tan for i in ins):
                raise LinearizeError(f"node {n.name}: Concat with a constant operand")
            tan[y] = node("Concat", [tan[i] for i in ins], "concat", **attrs)
        elif op == "MaxPool":
            tan[y] = maxpool_tangent(n, attrs, ins[0], tan[ins[0]], y, shapes, node, const)
        else:
            raise LinearizeError(f"node {n.name}: no linearisation rule for {op}")

    outputs = list(g.output)
    for o in g.output:
        if o.name not in tan:
            raise LinearizeError(f"output {o.name} does not depend on the input")
        shape = ["P"] + [d.dim_value for d in o.type.tensor_type.shape.dim][1:]
        nodes.append(helper.make_node("Identity", [tan[o.name]], [f"d_{o.name}"], name=f"out_d_{o.name}"))
        outputs.append(helper.make_tensor_value_info(f"d_{o.name}", TensorProto.FLOAT, shape))
    t_in = helper.make_tensor_value_info("tangents", TensorProto.FLOAT, ["P"] + x_shape[1:])
    graph = helper.make_graph(nodes, g.name + "_jvp", [g.input[0], t_in], outputs, inits)
    out = helper.make_model(graph, opset_imports=m.opset_import, producer_name="facesolve-linearize")
    out.ir_version = m.ir_version
    onnx.checker.check_model(out, full_check=True)
    return out


def maxpool_tangent(n, attrs, x, tx, y, shapes, node, const):
    k = list(attrs["kernel_shape"])
    s = list(attrs.get("strides", [1, 1]))
    pads = list(attrs.get("pads", [0, 0, 0, 0]))
    if k != s or any(pads) or len(k) != 2 or attrs.get("dilations", [1, 1]) != [1, 1] or attrs.get("ceil_mode", 0):
        raise LinearizeError(f"node {n.name}: MaxPool rule needs kernel == stride, no padding, no dilation")
    _, c, h, w = shapes[x]
    _, _, oh, ow = shapes[y]
    kh, kw = k
    if (oh * kh, ow * kw) != (h, w):
        # VALID pooling drops the last rows/columns: they get no tangent, so crop them first.
        starts = const(np.array([0, 0], np.int64), "starts")
        ends = const(np.array([oh * kh, ow * kw], np.int64), "ends")
        axes = const(np.array([2, 3], np.int64), "axes")
        x = node("Slice", [x, starts, ends, axes], "crop")
        tx = node("Slice", [tx, starts, ends, axes], "crop_t")
    # Nearest upsampling of the max by Reshape/Expand/Reshape, which every engine supports.
    up = node("Reshape", [y, const(np.array([1, c, oh, 1, ow, 1], np.int64), "s6")], "up6")
    up = node("Expand", [up, const(np.array([1, c, oh, kh, ow, kw], np.int64), "e6")], "upx")
    up = node("Reshape", [up, const(np.array([1, c, oh * kh, ow * kw], np.int64), "s4")], "up")
    mask = node("Cast", [node("Equal", [x, up], "argmax")], "mask", to=TensorProto.FLOAT)
    pool = dict(kernel_shape=k, strides=s)
    ties = node("AveragePool", [mask], "ties", **pool)
    picked = node("AveragePool", [node("Mul", [tx, mask], "masked_t")], "picked", **pool)
    return node("Div", [picked, ties], "maxpool_t")


if __name__ == "__main__":
    main()
