"""Mutation testing of the core: `python -m tests.mutation run`, then `python -m tests.mutation results`
(any mutmut command line; the settings are `[tool.mutmut]` in pyproject.toml).

mutmut 3 leaves every decorated function unmutated, and the inner loops of the core are `@kernel`s
(`pacnav_onboard/core/compiled.py`). Here numba is switched off (NUMBA_DISABLE_JIT=1: `kernel` returns
the Python function itself), so a kernel body is an ordinary function and is mutated as if it had no
decorator; mutmut's trampoline goes under `@kernel`, which then wraps it without compiling anything.
The decorator line itself is never mutated. Relies on mutmut's `MutationVisitor` (pinned to 3.x in
the `test` extra).
"""

from __future__ import annotations

import os

os.environ["NUMBA_DISABLE_JIT"] = "1"   # before numba is imported, here and in every forked worker

import libcst as cst  # noqa: E402
from mutmut.__main__ import cli  # noqa: E402
from mutmut.mutation.file_mutation import MutationVisitor  # noqa: E402

_skip_node_and_children = MutationVisitor._skip_node_and_children


def _is_kernel(node: cst.CSTNode) -> bool:
    return (isinstance(node, cst.FunctionDef) and len(node.decorators) == 1
            and isinstance(node.decorators[0].decorator, cst.Name) and node.decorators[0].decorator.value == "kernel")


def _skip_unless_kernel(self: MutationVisitor, node: cst.CSTNode) -> bool:
    if _is_kernel(node):
        # judged as the same function without its decorator
        return _skip_node_and_children(self, node.with_changes(decorators=[]))
    return _skip_node_and_children(self, node)


MutationVisitor._skip_node_and_children = _skip_unless_kernel

if __name__ == "__main__":
    cli()
