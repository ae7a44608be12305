"""Split a predictor graph at the disturbance token: the part that depends on the history alone
(E_φ, the token d_t of Eq. 2) and the rollout that takes the token as an input; and split that token
part again at its GRU's initial state, into the GRU over the history's first rows and the rest.

Why the first cut: a cruise decision imagines twice with the same history (two rounds); the token is
a function of the history only, so the runtime computes it once per decision and feeds it to both
rounds (DESIGN.md §8: "the token is computed once per decision"). The cut is found from the graph's
data flow, not from names: the frontier tensors are those that depend on the ``history`` input and
nothing else, and are consumed by a node that also depends on another input.

Why the second: the next decision's history begins with rows this one has already seen (it comes K
steps later: HISTORY − K rows are shared), and the GRU's state after those rows depends on nothing
else. Run over them between decisions, it leaves the decision the GRU over its K new rows only
(OnnxPredictor.prepare_history). The same recurrence, so the same token: a GRU from h over the last
rows, h being its state after the first rows, is the GRU over all of them.

The serialized ModelProto is edited with a few lines of protobuf (stdlib only: this ships on the
vehicle); the bundle's file and hash are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

from aquawam_edge.protobuf import fields as _fields
from aquawam_edge.protobuf import write_varint as _varint

# ModelProto.graph = 7; GraphProto: node 1, initializer 5, input 11, output 12, value_info 13;
# NodeProto: input 1, output 2, op_type 4, attribute 5; AttributeProto: name 1, i 3, s 4;
# ValueInfoProto: name 1, type 2; TypeProto.tensor_type 1; Tensor: elem_type 1, shape 2;
# TensorShapeProto.dim 1; Dimension: dim_value 1, dim_param 2; TensorProto name: 8.
_GRAPH, _NODE, _INIT, _INPUT, _OUTPUT, _VALUE_INFO = 7, 1, 5, 11, 12, 13
_SUBGRAPH_OPS = {"If", "Loop", "Scan"}  # their bodies reference outer tensors invisibly: no split
_FLOAT = 1
#: The symbolic length of the time axis of a history that the GRU split's parts take.
ROWS = "rows"


def _bytes_field(number: int, payload: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _strings(msg: bytes, number: int) -> list[str]:
    return [bytes(v).decode() for n, w, v, _ in _fields(msg) if n == number and w == 2]


def _sub(msg: bytes, number: int) -> bytes | None:
    return next((bytes(v) for n, w, v, _ in _fields(msg) if n == number and w == 2), None)


def _tensor_value_info(name: str, dims: list[int | str] | None = None, elem_type: int = _FLOAT) -> bytes:
    """ValueInfoProto {name, type: tensor(elem_type, float by default), shape ``dims`` (an int fixed, a
    str symbolic) or unknown}."""
    tensor_type = _varint(1 << 3 | 0) + _varint(elem_type)
    if dims is not None:
        shape = b"".join(_bytes_field(1, _varint(1 << 3 | 0) + _varint(d) if isinstance(d, int)
                                      else _bytes_field(2, d.encode())) for d in dims)
        tensor_type += _bytes_field(2, shape)
    type_proto = _bytes_field(1, tensor_type)
    return _bytes_field(1, name.encode()) + _bytes_field(2, type_proto)


def _tensor_type(value_info: bytes) -> bytes | None:
    """ValueInfoProto.type.tensor_type, None if not a tensor's."""
    t = _sub(value_info, 2)
    return _sub(t, 1) if t is not None else None


def _elem_type(value_info: bytes) -> int:
    """The element type of a tensor ValueInfoProto (TensorProto.DataType; float if not given)."""
    t = _tensor_type(value_info)
    if t is None:
        return _FLOAT
    return next((v for n, w, v, _ in _fields(t) if n == 1 and w == 0), _FLOAT)


def _dims(value_info: bytes) -> list[int | str | None] | None:
    """The shape of a tensor ValueInfoProto (a dim: its value, its symbol, or None), None if unknown."""
    t = _tensor_type(value_info)
    shape = _sub(t, 2) if t is not None else None
    if shape is None:
        return None
    out: list[int | str | None] = []
    for n, w, v, _ in _fields(shape):
        if n == 1 and w == 2:
            d = {m: val for m, _, val, _ in _fields(bytes(v))}
            out.append(d[1] if 1 in d else bytes(d[2]).decode() if 2 in d else None)
    return out


def _attributes(node: bytes) -> dict[str, int | bytes]:
    """A node's int (i) and string (s) attributes by name."""
    out: dict[str, int | bytes] = {}
    for n, w, v, _ in _fields(node):
        if n == 5 and w == 2:
            a = {m: val for m, _, val, _ in _fields(bytes(v))}
            name = bytes(a[1]).decode() if 1 in a else ""
            if 3 in a:
                out[name] = a[3]
            elif 4 in a:
                out[name] = bytes(a[4])
    return out


class _Graph:
    """A parsed ModelProto: its nodes' inputs and outputs, initializers, graph inputs and outputs, and
    the means to write a model of a subset of its nodes."""

    def __init__(self, model: bytes) -> None:
        self.top = list(_fields(model))
        graph = next((bytes(v) for n, w, v, _ in self.top if n == _GRAPH and w == 2), None)
        self.ok = graph is not None
        self.gfields = list(_fields(graph)) if graph is not None else []
        g = self.gfields
        self.inits = {_strings(bytes(v), 8)[0]: raw for n, _, v, raw in g if n == _INIT}
        self.inputs = {_strings(bytes(v), 1)[0]: raw for n, _, v, raw in g if n == _INPUT}
        self.input_info = {_strings(bytes(v), 1)[0]: bytes(v) for n, _, v, _ in g if n == _INPUT}
        self.outputs = [_strings(bytes(v), 1)[0] for n, _, v, _ in g if n == _OUTPUT]
        self.output_raw = [raw for n, _, _, raw in g if n == _OUTPUT]
        self.nodes = []  # (NodeProto bytes, inputs, outputs, op_type)
        for n, _, v, _ in g:
            if n == _NODE:
                node = bytes(v)
                op = next((bytes(x).decode() for m, w, x, _ in _fields(node) if m == 4 and w == 2), "")
                self.nodes.append((node, _strings(node, 1), _strings(node, 2), op))
        self.producer = {o: k for k, (_, _, outs, _) in enumerate(self.nodes) for o in outs}

    def has_control_flow(self) -> bool:
        return any(op in _SUBGRAPH_OPS for *_, op in self.nodes)

    def needed(self, targets, stop=frozenset()) -> list[int]:
        """The nodes ``targets`` are computed from, not looking past the tensors in ``stop``."""
        seen, stack = set(), list(targets)
        while stack:
            t = stack.pop()
            k = self.producer.get(t)
            if t in stop or k is None or k in seen:
                continue
            seen.add(k)
            stack.extend(i for i in self.nodes[k][1] if i)
        return sorted(seen)

    def build(self, node_ids: list[int], graph_inputs: list[bytes], graph_outputs: list[bytes]) -> bytes:
        used = {i for k in node_ids for i in self.nodes[k][1]}
        body = b"".join(raw for n, _, _, raw in self.gfields if n not in (_NODE, _INIT, _INPUT, _OUTPUT, _VALUE_INFO))
        body += b"".join(_bytes_field(_NODE, self.nodes[k][0]) for k in node_ids)
        body += b"".join(raw for name, raw in self.inits.items() if name in used)
        body += b"".join(graph_inputs) + b"".join(graph_outputs)
        head = b"".join(raw for n, _, _, raw in self.top if n != _GRAPH)
        return head + _bytes_field(_GRAPH, body)


@dataclass(frozen=True)
class SplitGraph:
    """token_model: history → the frontier tensors; rollout_model: the graph's other inputs + the
    frontier tensors → the graph's outputs. frontier: the tensor names at the cut (float32)."""

    token_model: bytes
    rollout_model: bytes
    frontier: tuple[str, ...]


def split_at_history(model: bytes, history: str = "history") -> SplitGraph | None:
    """Cut ``model`` (a serialized ONNX ModelProto) between its history-only part and the rest; None
    when there is nothing to cut (no history-only computation, the history itself used directly by
    the rest, or control-flow nodes)."""
    g = _Graph(model)
    if not g.ok or history not in g.inputs or g.has_control_flow():
        return None
    deps: dict[str, frozenset] = {name: frozenset({name}) for name in g.inputs if name not in g.inits}
    for _, ins, outs, _ in g.nodes:
        d = frozenset().union(*(deps.get(i, frozenset()) for i in ins if i))
        for o in outs:
            deps[o] = d
    only = frozenset({history})
    frontier: list[str] = []
    for _, ins, outs, _ in g.nodes:
        if frozenset().union(*(deps[o] for o in outs)) != only:
            frontier += [i for i in ins if i and deps.get(i) == only and i not in frontier]
    if not frontier or history in frontier or any(deps.get(o) == only for o in g.outputs):
        return None
    token = g.build(g.needed(frontier), [g.inputs[history]],
                    [_bytes_field(_OUTPUT, _tensor_value_info(t)) for t in frontier])
    rest_inputs = [raw for name, raw in g.inputs.items() if name != history]
    rollout = g.build(g.needed(g.outputs, set(frontier)), rest_inputs + [_bytes_field(_INPUT, _tensor_value_info(t))
                                                                         for t in frontier], g.output_raw)
    return SplitGraph(token, rollout, tuple(frontier))


@dataclass(frozen=True)
class GruSplit:
    """A token graph cut at its GRU's initial state. prefix_model: the first rows of the history
    [1, rows, D] → ``state_out``, the GRU's state after them [1, 1, hidden]; suffix_model: the rows
    after those + that state as ``state_in`` (the GRU's initial state) → the token graph's outputs."""

    prefix_model: bytes
    suffix_model: bytes
    state_in: str
    state_out: str
    hidden: int


def split_at_gru(token_model: bytes, history: str = "history") -> GruSplit | None:
    """Cut a token graph (SplitGraph.token_model) at the initial state of its one GRU; None when the
    graph is not of that form: not exactly one GRU; a GRU that runs backwards or both ways, takes
    sequence lengths, has no initial-state input, or whose every-step output is read; a history
    input that is not [1, T, D]. That the rows before the GRU are computed row by row (so the cut
    gives the whole graph's token) is checked on numbers by the caller (OnnxPredictor.use_gru_split)."""
    g = _Graph(token_model)
    if not g.ok or history not in g.inputs or g.has_control_flow():
        return None
    grus = [k for k, (*_, op) in enumerate(g.nodes) if op == "GRU"]
    if len(grus) != 1:
        return None
    node, ins, outs, _ = g.nodes[grus[0]]
    attrs = _attributes(node)
    if attrs.get("direction", b"forward") != b"forward" or attrs.get("layout", 0) != 0 or "hidden_size" not in attrs:
        return None
    if len(ins) < 6 or not ins[5] or (len(ins) > 4 and ins[4]) or len(outs) < 2 or not outs[1]:
        return None
    state_in, state_out, hidden = ins[5], outs[1], int(attrs["hidden_size"])
    if outs[0] and (outs[0] in g.outputs or any(outs[0] in i for _, i, _, _ in g.nodes)):
        return None
    dims = _dims(g.input_info[history])
    if dims is None or len(dims) != 3 or dims[0] != 1 or not isinstance(dims[2], int):
        return None
    rows = _tensor_value_info(history, [1, ROWS, dims[2]], _elem_type(g.input_info[history]))
    rows_input = _bytes_field(_INPUT, rows)
    prefix = g.build(g.needed([state_out]), [rows_input],
                     [_bytes_field(_OUTPUT, _tensor_value_info(state_out, [1, 1, hidden]))])
    suffix = g.build(g.needed(g.outputs, {state_in}),
                     [rows_input, _bytes_field(_INPUT, _tensor_value_info(state_in, [1, 1, hidden]))], g.output_raw)
    return GruSplit(prefix, suffix, state_in, state_out, hidden)
