"""Walk a CasADi SX function's algorithm with a pluggable arithmetic.

One walker serves every numeric side of the project: numpy float64 arrays for
batched evaluation (training data, dense grids) and rigorous intervals for the
proof.  A backend supplies ``const``, ``unary`` and ``binary``; the walker maps
CasADi op codes onto them, so a system is evaluated exactly the way CasADi
would evaluate it, operation by operation.
"""

from __future__ import annotations

from typing import Any, Protocol

import casadi as ca
import numpy as np

UNARY_OPS = {
    ca.OP_NEG: "neg",
    ca.OP_SQ: "sq",
    ca.OP_TWICE: "twice",
    ca.OP_SQRT: "sqrt",
    ca.OP_SIN: "sin",
    ca.OP_COS: "cos",
    ca.OP_TAN: "tan",
    ca.OP_EXP: "exp",
    ca.OP_LOG: "log",
    ca.OP_TANH: "tanh",
    ca.OP_FABS: "fabs",
    ca.OP_INV: "inv",
    ca.OP_LOG1P: "log1p",
    ca.OP_EXPM1: "expm1",
    ca.OP_ASSIGN: "assign",
}
BINARY_OPS = {
    ca.OP_ADD: "add",
    ca.OP_SUB: "sub",
    ca.OP_MUL: "mul",
    ca.OP_DIV: "div",
    ca.OP_FMIN: "fmin",
    ca.OP_FMAX: "fmax",
    ca.OP_CONSTPOW: "constpow",
    ca.OP_POW: "pow",
}
OP_NAMES = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}


class UnsupportedOperation(ValueError):
    """Raised when an expression uses an operation a backend cannot evaluate."""


class Backend(Protocol):
    def const(self, value: float, batch: int) -> Any: ...
    def unary(self, name: str, a: Any) -> Any: ...
    def binary(self, name: str, a: Any, b: Any, b_const: float | None) -> Any: ...


class Program:
    """The flattened algorithm of an SX function, read once."""

    def __init__(self, function: ca.Function):
        if not function.is_a("SXFunction"):
            raise TypeError("Program needs an SX function")
        self.function = function
        self.n_in = function.n_in()
        self.out_shapes = [function.size_out(i) for i in range(function.n_out())]
        # Column-major dense position of each structural nonzero: a sparse output (a diagonal,
        # a jacobian) is written where it belongs, so outputs always come back dense.
        self.out_positions = [list(function.sparsity_out(i).find()) for i in range(function.n_out())]
        self.instructions = []
        const_of: dict[int, float] = {}
        for k in range(function.n_instructions()):
            op = function.instruction_id(k)
            ins = list(function.instruction_input(k))
            outs = list(function.instruction_output(k))
            if op == ca.OP_CONST:
                value = float(function.instruction_constant(k))
                const_of[outs[0]] = value
                self.instructions.append((op, ins, outs, value))
                continue
            if op not in (ca.OP_INPUT, ca.OP_OUTPUT) and op not in UNARY_OPS and op not in BINARY_OPS:
                raise UnsupportedOperation(
                    f"operation '{OP_NAMES.get(op, op)}' is not supported by the evaluator; "
                    "write the system with + - * / sq sqrt pow sin cos tan exp log tanh fabs fmin fmax"
                )
            # A work slot is reused, so constants are looked up at the time of use.
            extra = None
            if op in BINARY_OPS and len(ins) == 2 and ins[1] in const_of:
                extra = const_of[ins[1]]
            for o in outs[:1]:
                if op != ca.OP_OUTPUT:
                    const_of.pop(o, None)
            self.instructions.append((op, ins, outs, extra))

    def run(self, backend: Backend, inputs: list[list[Any]], batch: int) -> list[list[Any]]:
        """Evaluate; ``inputs[i][j]`` is nonzero j of input i; returns each output dense, column-major."""
        work: dict[int, Any] = {}
        outputs: list[list[Any]] = [
            [backend.const(0.0, batch) for _ in range(r * c)] for r, c in self.out_shapes
        ]
        for op, ins, outs, extra in self.instructions:
            if op == ca.OP_CONST:
                work[outs[0]] = backend.const(extra, batch)
            elif op == ca.OP_INPUT:
                work[outs[0]] = inputs[ins[0]][ins[1]]
            elif op == ca.OP_OUTPUT:
                outputs[outs[0]][self.out_positions[outs[0]][outs[1]]] = work[ins[0]]
            elif op in UNARY_OPS:
                work[outs[0]] = backend.unary(UNARY_OPS[op], work[ins[0]])
            else:
                work[outs[0]] = backend.binary(BINARY_OPS[op], work[ins[0]], work[ins[1]], extra)
        return outputs


class NumpyBackend:
    """Plain float64 evaluation over a batch of points."""

    _UNARY = {
        "neg": np.negative,
        "sq": np.square,
        "twice": lambda a: 2.0 * a,
        "sqrt": np.sqrt,
        "sin": np.sin,
        "cos": np.cos,
        "tan": np.tan,
        "exp": np.exp,
        "log": np.log,
        "tanh": np.tanh,
        "fabs": np.abs,
        "inv": lambda a: 1.0 / a,
        "log1p": np.log1p,
        "expm1": np.expm1,
        "assign": lambda a: a,
    }
    _BINARY = {
        "add": np.add,
        "sub": np.subtract,
        "mul": np.multiply,
        "div": np.divide,
        "fmin": np.minimum,
        "fmax": np.maximum,
        "constpow": np.power,
        "pow": np.power,
    }

    def const(self, value: float, batch: int) -> np.ndarray:
        return np.full(batch, value)

    def unary(self, name: str, a: np.ndarray) -> np.ndarray:
        return self._UNARY[name](a)

    def binary(self, name: str, a: np.ndarray, b: np.ndarray, b_const: float | None) -> np.ndarray:
        return self._BINARY[name](a, b)


def evaluate_numpy(program: Program, *arrays: np.ndarray) -> list[np.ndarray]:
    """Evaluate a program on batches; each array is (N, nnz of that input), dense inputs.

    Returns one array per output of shape (N, rows, cols) in column-major nonzero order
    reshaped to the output's dense shape.
    """
    batch = arrays[0].shape[0]
    inputs = [[np.asarray(a[:, j], dtype=float) for j in range(a.shape[1])] for a in arrays]
    with np.errstate(all="ignore"):
        outs = program.run(NumpyBackend(), inputs, batch)
    result = []
    for (rows, cols), values in zip(program.out_shapes, outs):
        stacked = np.stack([np.broadcast_to(v, (batch,)) for v in values], axis=1) if values else np.zeros((batch, 0))
        result.append(stacked.reshape(batch, cols, rows).transpose(0, 2, 1))
    return result
