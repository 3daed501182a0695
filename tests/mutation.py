"""Mutation testing of the core: `python -m tests.mutation run`, then `python -m tests.mutation results`
(any mutmut command line; the settings are `[tool.mutmut]` in pyproject.toml).

mutmut 3 leaves every decorated function unmutated, and the inner loops of the core are `@kernel`s
(`pacnav_onboard/core/compiled.py`). Here a kernel is mutated as if it had no decorator (the decorator
line itself never is), and every kernel of a mutated module runs as the plain Python function: mutmut's
trampoline, which picks the active mutant, goes under `@kernel` and cannot be compiled, and neither can
a mutant that calls it. Kernels of modules left unmutated (the tracker) are compiled as in flight, which
keeps a pipeline test as fast as usual. Relies on mutmut's `MutationVisitor` (3.x, the `test` extra).
"""

from __future__ import annotations

import libcst as cst
import numba
from mutmut.__main__ import cli
from mutmut.mutation.file_mutation import MutationVisitor

_skip_node_and_children = MutationVisitor._skip_node_and_children
_njit = numba.njit


def _is_kernel(node: cst.CSTNode) -> bool:
    return (isinstance(node, cst.FunctionDef) and len(node.decorators) == 1
            and isinstance(node.decorators[0].decorator, cst.Name) and node.decorators[0].decorator.value == "kernel")


def _skip_unless_kernel(self: MutationVisitor, node: cst.CSTNode) -> bool:
    if _is_kernel(node):   # judged as the same function without its decorator
        return _skip_node_and_children(self, node.with_changes(decorators=[]))
    return _skip_node_and_children(self, node)


def _njit_unless_mutated(*args, **kwargs):
    compile_ = _njit(*args, **kwargs)

    def decorate(function):
        # mutmut imports its trampoline into every module it mutated (a trampoline wraps the original)
        mutated = "_mutmut_mutated" in getattr(function, "__wrapped__", function).__globals__
        return function if mutated else compile_(function)
    return decorate


MutationVisitor._skip_node_and_children = _skip_unless_kernel
numba.njit = _njit_unless_mutated

if __name__ == "__main__":
    cli()
