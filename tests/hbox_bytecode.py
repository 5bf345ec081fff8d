"""The real-time path's bytecode check, shared by the tests that scan code run per tick.

:func:`builds` lists the instructions of a code object (and of the code nested in it) that
build a container or a function: what a function on the tick must not do (no allocation).
"""

from __future__ import annotations

import dis
import types

#: opcodes that build a container (or a function, for a comprehension or lambda)
BUILDS = frozenset(
    {
        "BUILD_TUPLE",
        "BUILD_LIST",
        "BUILD_SET",
        "BUILD_MAP",
        "BUILD_CONST_KEY_MAP",
        "BUILD_SLICE",
        "LIST_APPEND",
        "LIST_EXTEND",
        "SET_ADD",
        "SET_UPDATE",
        "MAP_ADD",
        "DICT_UPDATE",
        "DICT_MERGE",
        "MAKE_FUNCTION",
        "CALL_FUNCTION_EX",
    }
)


def builds(code: types.CodeType) -> list[str]:
    """``"line N: OPNAME"`` for each building instruction in ``code`` and the code nested in it."""
    found = [
        f"line {i.positions.lineno if i.positions else None}: {i.opname}"
        for i in dis.get_instructions(code)
        if i.opname in BUILDS
    ]
    for const in code.co_consts:  # nested code (a comprehension on older Pythons, a closure)
        if isinstance(const, types.CodeType):
            found.extend(builds(const))
    return found
