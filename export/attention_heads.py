"""Fold the head split and merge around ONNX ``Attention`` into the operator (3D form).

torch's exporter writes ``scaled_dot_product_attention`` as ONNX's ``Attention`` (opset 23)
on 4D operands, so every query, key and value arrives through ``Reshape([B, L, H, D/H])`` and
``Transpose([0, 2, 1, 3])``, and the output leaves through the inverse pair. ``Attention``
also takes 3D operands [B, L, H·D/H] with ``q_num_heads`` / ``kv_num_heads`` and then returns
[B, L, H·D/H] itself: :func:`fold_attention_heads` rewrites each node whose three operands
and output have exactly that shape chain (an expert graph of the paper config has 16 such
nodes, 96 Reshape/Transpose in all), and drops what no longer feeds anything. The values are
unchanged; the export's parity gate checks the folded graphs against PyTorch.
"""

from __future__ import annotations

import onnx
from onnx import numpy_helper

SPLIT_PERM = [0, 2, 1, 3]  # [B, L, H, d] <-> [B, H, L, d]


class _Graph:
    """Producer / consumer / constant lookups over one graph."""

    def __init__(self, graph: onnx.GraphProto) -> None:
        self.producer = {out: node for node in graph.node for out in node.output}
        self.consumers: dict[str, list[onnx.NodeProto]] = {}
        for node in graph.node:
            for name in node.input:
                self.consumers.setdefault(name, []).append(node)
        self.constants = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
        for node in graph.node:
            if node.op_type == "Constant" and node.attribute and node.attribute[0].name == "value":
                self.constants[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
        self.outputs = {o.name for o in graph.output}

    def only_consumer(self, name: str) -> onnx.NodeProto | None:
        users = self.consumers.get(name, [])
        return users[0] if len(users) == 1 and name not in self.outputs else None

    def shape_tail(self, shape_input: str, count: int) -> list[int] | None:
        """The last ``count`` entries of a Reshape target that are constants, or None."""
        if shape_input in self.constants:
            values = self.constants[shape_input].reshape(-1).tolist()
            return values[-count:] if len(values) >= count else None
        node = self.producer.get(shape_input)
        if node is None or node.op_type != "Concat" or len(node.input) < count:
            return None
        tail = []
        for name in node.input[-count:]:
            value = self.constants.get(name)
            if value is None or value.size != 1:
                return None
            tail.append(int(value.reshape(-1)[0]))
        return tail


def _is_transpose(node: onnx.NodeProto | None) -> bool:
    if node is None or node.op_type != "Transpose":
        return False
    perm = [list(a.ints) for a in node.attribute if a.name == "perm"]
    return perm == [SPLIT_PERM]


def _split_source(g: _Graph, name: str, ranks: dict[str, int]) -> tuple[str, int, int] | None:
    """``(x, H, d)`` when ``name`` is ``Transpose(Reshape(x, [.., .., H, d]))`` of a 3D x."""
    transpose = g.producer.get(name)
    if not _is_transpose(transpose):
        return None
    reshape = g.producer.get(transpose.input[0])
    if reshape is None or reshape.op_type != "Reshape" or ranks.get(reshape.input[0]) != 3:
        return None
    tail = g.shape_tail(reshape.input[1], 2)
    if tail is None or min(tail) < 1:
        return None
    return reshape.input[0], tail[0], tail[1]


def _merge_target(g: _Graph, name: str, width: int, ranks: dict[str, int]) -> onnx.NodeProto | None:
    """The Reshape that ``Transpose`` → ``Reshape([.., .., width])`` turns ``name`` into (a
    3D result)."""
    transpose = g.only_consumer(name)
    if not _is_transpose(transpose):
        return None
    reshape = g.only_consumer(transpose.output[0])
    if reshape is None or reshape.op_type != "Reshape" or ranks.get(reshape.output[0]) != 3:
        return None
    return reshape if g.shape_tail(reshape.input[1], 1) == [width] else None


def _ranks(model: onnx.ModelProto) -> dict[str, int]:
    inferred = onnx.shape_inference.infer_shapes(model)
    infos = [*inferred.graph.value_info, *inferred.graph.input, *inferred.graph.output]
    return {
        info.name: len(info.type.tensor_type.shape.dim)
        for info in infos
        if info.type.tensor_type.HasField("shape")
    }


def _prune(graph: onnx.GraphProto) -> None:
    """Drop nodes (and initializers) whose outputs feed nothing, until none is left."""
    outputs = {o.name for o in graph.output}
    while True:
        used = {name for node in graph.node for name in node.input} | outputs
        dead = [n for n in graph.node if not any(o in used for o in n.output)]
        if not dead:
            break
        for node in dead:
            graph.node.remove(node)
    used = {name for node in graph.node for name in node.input} | outputs
    for init in [t for t in graph.initializer if t.name not in used]:
        graph.initializer.remove(init)
    produced = {name for node in graph.node for name in node.output}
    for info in [v for v in graph.value_info if v.name not in produced]:
        graph.value_info.remove(info)


def fold_attention_heads(model: onnx.ModelProto) -> int:
    """Rewrite every foldable ``Attention`` node of ``model`` (in place) to its 3D form; the
    number rewritten."""
    graph = model.graph
    g = _Graph(graph)
    ranks = _ranks(model)
    folded = 0
    for node in list(graph.node):
        if node.op_type != "Attention" or node.domain not in ("", "ai.onnx"):
            continue
        if any(a.name in ("q_num_heads", "kv_num_heads") for a in node.attribute):
            continue
        if len(node.output) > 1 and any(node.output[1:]):
            continue  # present-key/value outputs keep their 4D layout
        sources = [_split_source(g, name, ranks) for name in node.input[:3]]
        if any(s is None for s in sources):
            continue
        heads = {s[1:] for s in sources}
        if len(heads) != 1:
            continue
        ((num_heads, head_dim),) = heads
        target = _merge_target(g, node.output[0], num_heads * head_dim, ranks)
        if target is None:
            continue
        for slot, (source, _, _) in enumerate(sources):
            node.input[slot] = source
        node.attribute.extend(
            [
                onnx.helper.make_attribute("q_num_heads", num_heads),
                onnx.helper.make_attribute("kv_num_heads", num_heads),
            ]
        )
        node.output[0] = target.output[0]
        target.output[0] = target.output[0] + "_unfolded"
        folded += 1
    if folded:
        _prune(graph)
    return folded


def has_unfolded_heads(model: onnx.ModelProto) -> bool:
    """Whether an ``Attention`` node still takes a head-split operand (a test helper)."""
    g = _Graph(model.graph)
    return any(
        _is_transpose(g.producer.get(name))
        for node in model.graph.node
        if node.op_type == "Attention"
        for name in node.input[:3]
    )
