"""Operation counts of CasADi SX functions: what becomes firmware cycles."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

_NOT_OPS = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_PARAMETER}
_TRIG = {ca.OP_SIN, ca.OP_COS}


@dataclass(frozen=True)
class OpCount:
    ops: int  # arithmetic operations, sin/cos included
    trig: int  # sin and cos calls

    def __str__(self) -> str:
        return f"{self.ops} ops ({self.trig} sin/cos)"


def count_ops(f: ca.Function) -> OpCount:
    ids = [f.instruction_id(k) for k in range(f.n_instructions())]
    return OpCount(sum(i not in _NOT_OPS for i in ids), sum(i in _TRIG for i in ids))
