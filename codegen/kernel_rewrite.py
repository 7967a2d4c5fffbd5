"""Statement-level rewrites of the firmware kernels (CasADi's SX C) for a small register file.

CasADi writes a kernel as straight-line statements over a few reused locals: ``aK=arg[i]? arg[i][j] :
0;`` (a load), ``aK=<expression of locals>;`` and ``if (res[i]!=0) res[i][j]=aK;`` (a store), and it
loads each input element once, at the point of the output that needs it first. The update step then
keeps every old estimate and covariance live until the last mode's mixing reads it, about 90 values
against the 16 double registers of a Cortex-M7, and the compiler spills most of them. Two rewrites:

* :func:`drop_null_tests`: the embedded API passes every ``arg`` and ``res`` array (never a null
  pointer), so CasADi's tests for null arrays are dropped; they compile to nothing once the kernel is
  inlined where the arrays are known, but not where they come from pointer arguments.
* :func:`reload_inputs`: where an input element is used more than ``reuse_window`` statements after
  it was last loaded, it is loaded again from its array instead of being kept in a local. Valid only
  where the kernel's outputs overlap none of its inputs (the embedded API's IMM cycles, which read one
  state bank and write the other): the inputs then do not change during the kernel, and each
  reload reads the value the first load read, so the results are bit for bit those of CasADi's text.

The statements are renamed to single assignment (``v<n>`` locals, ``l<n>`` for reloaded inputs); the
operations and their order are CasADi's.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

__all__ = ["KernelRewriteError", "drop_null_tests", "reload_inputs", "REUSE_WINDOW"]

#: Statements within which an input element loaded once is used from its local (measured on the
#: Cortex-M7 and -M4F update steps: shorter windows reload more, longer ones spill more).
REUSE_WINDOW = 100

_LOCAL = re.compile(r"\ba\d+\b")
_LOAD = re.compile(r"^  (a\d+)=arg\[(\d+)\]\? arg\[\2\]\[(\d+)\] : 0;$")
_STORE = re.compile(r"^  if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=(a\d+);$")
_ASSIGN = re.compile(r"^  (a\d+)=([^;]*);$")
_DECLARATION = re.compile(r"^  casadi_real a\d+(, a\d+)*;$")


class KernelRewriteError(RuntimeError):
    """A kernel statement is not of a form CasADi emits."""


@dataclass(frozen=True)
class _Statement:
    kind: str           # "load", "op", "store" or "return"
    target: str         # the SSA name defined ("" for a store or the return)
    array: tuple        # (i, j) of arg[i][j] or res[i][j]; () for an op
    text: str           # op: the expression with {name} for each SSA operand
    uses: tuple


def drop_null_tests(kernel: str) -> str:
    """``kernel`` with CasADi's null-array tests removed (``arg[i]? arg[i][j] : 0`` -> ``arg[i][j]``,
    ``if (res[i]!=0) res[i][j]=...`` -> ``res[i][j]=...``)."""
    kernel = re.sub(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0", r"arg[\1][\2]", kernel)
    return re.sub(r"if \(res\[(\d+)\]!=0\) res\[\1\]", r"res[\1]", kernel)


def _parse(body: list[str]) -> list[_Statement]:
    """The statements of a kernel body (without its declarations) in single assignment."""
    current, statements = {}, []

    def operand(match: re.Match) -> str:
        if match.group(0) not in current:
            raise KernelRewriteError(f"{match.group(0)} read before it is assigned")
        return "{" + current[match.group(0)] + "}"

    for line in body:
        name = f"v{len(statements)}"
        if match := _LOAD.match(line):
            statements.append(_Statement("load", name, (int(match.group(2)), int(match.group(3))), "", ()))
            current[match.group(1)] = name
        elif match := _STORE.match(line):
            value = operand(re.match(_LOCAL, match.group(3)))[1:-1]
            statements.append(_Statement("store", "", (int(match.group(1)), int(match.group(2))), "", (value,)))
        elif line == "  return 0;":
            statements.append(_Statement("return", "", (), "", ()))
        elif match := _ASSIGN.match(line):
            expression = _LOCAL.sub(operand, match.group(2))
            statements.append(_Statement("op", name, (), expression, tuple(re.findall(r"\{(v\d+)\}", expression))))
            current[match.group(1)] = name
        else:
            raise KernelRewriteError(f"unexpected kernel statement {line.strip()!r}")
    return statements


def reload_inputs(kernel: str, reuse_window: int = REUSE_WINDOW) -> str:
    """``kernel`` (one CasADi kernel definition) in single assignment, each input element reloaded
    from ``arg`` where its previous load is more than ``reuse_window`` statements back, and without
    null-array tests (:func:`drop_null_tests`).

    Raises
    ------
    KernelRewriteError
        A statement is not of the forms CasADi emits, or a local is read before it is assigned.
    """
    lines = kernel.rstrip("\n").split("\n")
    head, tail = (lines[:2] if lines[0].startswith("/*") else lines[:1]), lines[-1]
    body = [line for line in lines[len(head):-1] if not _DECLARATION.match(line)]
    if tail != "}":
        raise KernelRewriteError("a kernel definition ends with its closing brace")
    statements = _parse(body)
    loads = {s.target: s.array for s in statements if s.kind == "load"}
    out, last_load, names, counter = [], {}, [], itertools.count()

    def value(name: str) -> str:
        if name not in loads:
            return name
        element = loads[name]
        if element in last_load and len(out) - last_load[element][1] <= reuse_window:
            last_load[element] = (last_load[element][0], len(out))
            return last_load[element][0]
        local = f"l{next(counter)}"
        names.append(local)
        out.append(f"  {local}=arg[{element[0]}][{element[1]}];")
        last_load[element] = (local, len(out))
        return local

    for s in statements:
        if s.kind == "op":
            expression = re.sub(r"\{(v\d+)\}", lambda m: value(m.group(1)), s.text)
            names.append(s.target)
            out.append(f"  {s.target}={expression};")
        elif s.kind == "store":
            out.append(f"  res[{s.array[0]}][{s.array[1]}]={value(s.uses[0])};")
        elif s.kind == "return":
            out.append("  return 0;")
    declared = sorted(set(names), key=lambda n: (n[0], int(n[1:])))
    declarations = ["  casadi_real " + ", ".join(declared[i:i + 12]) + ";" for i in range(0, len(declared), 12)]
    return "\n".join([*head, *declarations, *out, tail]) + "\n"
