"""Every public function and method of ``radmesh`` has a typed signature.

Public means: a module-level function or a method of a module-level class whose name does not
start with ``_``. Functions nested in other functions and numba kernels (decorated with
``njit``/``numba.jit``, where annotations would change compilation) are exempt, as are the
``self``/``cls`` parameters.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "radmesh"


def _is_numba(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for d in fn.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = ast.unparse(target)
        if name.split(".")[-1] in ("njit", "jit", "vectorize", "guvectorize") or name.startswith("numba."):
            return True
    return False


def _missing(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> list[str]:
    a = fn.args
    params = a.posonlyargs + a.args + a.kwonlyargs
    params += [p for p in (a.vararg, a.kwarg) if p is not None]
    out = [p.arg for p in params if p.annotation is None and p.arg not in ("self", "cls")]
    if fn.returns is None:
        out.append("return")
    return out


def untyped(source: str, label: str) -> list[str]:
    """``"label:line name(missing, ...)"`` for every public, non-nested, non-numba function or
    method of ``source`` lacking a parameter or return annotation."""
    found: list[str] = []

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                # the body is not visited: functions defined inside are nested
                if not node.name.startswith("_") and not _is_numba(node):
                    miss = _missing(node)
                    if miss:
                        found.append(f"{label}:{node.lineno} {node.name}({', '.join(miss)})")
            elif isinstance(node, ast.ClassDef):
                visit(node.body)
            elif isinstance(node, (ast.If, ast.Try)):
                visit(node.body)
                visit(node.orelse)
                for h in getattr(node, "handlers", []):
                    visit(h.body)
                visit(getattr(node, "finalbody", []))

    visit(ast.parse(source).body)
    return found


def test_untyped_flags_offenders_and_spares_exempt_functions():
    src = (
        "import numba\n"
        "def ok(a: int, *b: int, c: str = 'x', **d: float) -> None: ...\n"
        "def no_ret(a: int): ...\n"
        "def no_param(a, b: int) -> int:\n"
        "    def inner(x): ...\n"
        "    return b\n"
        "def _private(a): ...\n"
        "@numba.njit(cache=True)\n"
        "def kernel(a): ...\n"
        "class C:\n"
        "    def m(self, q) -> int: ...\n"
        "    @classmethod\n"
        "    def k(cls) -> C: ...\n"
        "    def _p(self, q): ...\n"
    )
    assert untyped(src, "m.py") == ["m.py:3 no_ret(return)", "m.py:4 no_param(a)",
                                    "m.py:11 m(q)"]


def test_public_radmesh_functions_are_typed():
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) > 50
    offenders: list[str] = []
    for path in files:
        offenders += untyped(path.read_text(encoding="utf-8"), str(path.relative_to(PACKAGE.parent)))
    assert not offenders, (f"{len(offenders)} public functions lack annotations:\n"
                           + "\n".join(offenders))
