"""Statement-level rewrites of the firmware kernels (CasADi's SX C) for a small register file.

CasADi writes a kernel as straight-line statements over a few reused locals: ``aK=arg[i]? arg[i][j] :
0;`` (a load), ``aK=<expression of locals>;`` and ``if (res[i]!=0) res[i][j]=aK;`` (a store), and it
loads each input element once, at the point of the output that needs it first. The update step then
keeps every old estimate and covariance live until the last mode's mixing reads it, about 90 values
against the 16 double registers of a Cortex-M7, and the compiler spills most of them. Two rewrites:

* :func:`drop_null_tests`: the embedded API passes every ``arg`` and ``res`` array (never a null
  pointer), so CasADi's tests for null arrays are dropped; they compile to nothing once the kernel is
  inlined where the arrays are known, but not where they come from pointer arguments.
* :func:`reload_inputs`: where a value is used more than ``reuse_window`` statements after its last
  use, it is read again instead of being kept in a local, if that costs about one instruction: an
  input element is loaded again, a one-instruction operation of input elements (a difference of two
  old estimates, a transition probability times a mode probability) is computed again, and an
  output already stored is loaded back. Valid only where the kernel's outputs overlap none of its
  inputs (the embedded API's IMM cycles, which read one state bank and write the other): the
  inputs then do not change during the kernel, and every value read again has the bits it had, so
  the results are bit for bit those of CasADi's text.

The statements are renamed to single assignment (``v<n>`` locals, ``l<n>`` for values read again);
the operations and their order are CasADi's.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

__all__ = ["KernelRewriteError", "drop_null_tests", "reload_inputs", "REUSE_WINDOW"]

#: Statements within which a value last used is used again from its local (measured on the Cortex-M7
#: and -M4F update steps: 50 and 150 gave more instructions than 100; shorter windows read again
#: more often, longer ones spill more).
REUSE_WINDOW = 100

_LOCAL = re.compile(r"\ba\d+\b")
_LOAD = re.compile(r"^  (a\d+)=arg\[(\d+)\]\? arg\[\2\]\[(\d+)\] : 0;$")
_STORE = re.compile(r"^  if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=(a\d+);$")
_ASSIGN = re.compile(r"^  (a\d+)=([^;]*);$")
#: An operation of one instruction: + - * of two operands, a negation, casadi_fabs or casadi_sq.
_CHEAP = re.compile(r"\((\{v\d+\})[-+*](\{v\d+\})\)|\(-\{v\d+\}\)|casadi_(fabs|sq)\(\{v\d+\}\)")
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


class _Emitter:
    """Emits statements in order, reading each value from a local while it was last used within the
    window, and otherwise re-reading it: an input element by loading it again, a one-instruction
    operation of inputs (:data:`_CHEAP`) by computing it again, a stored output by loading it back."""

    def __init__(self, statements: list[_Statement], reuse_window: int, mirrors: dict[int, int]):
        self.window, self.out, self.names, self.counter = reuse_window, [], [], itertools.count()
        self.mirrors = mirrors
        self.loads = {s.target: s.array for s in statements if s.kind == "load"}
        self.ops = {s.target: s for s in statements if s.kind == "op"}
        self.recomputed = {s.target for s in statements if s.kind == "op" and s.uses and _CHEAP.fullmatch(s.text)
                           and all(u in self.loads for u in s.uses)}
        self.stored, self.recent = {}, {}

    def _fresh(self, name: str, text: str) -> str:
        local = f"l{next(self.counter)}"
        self.names.append(local)
        self.out.append(f"  {local}={text};")
        self.recent[name] = (local, len(self.out))
        return local

    def value(self, name: str) -> str:
        """The C name that holds ``name`` at this point of the output."""
        if name in self.recent and len(self.out) - self.recent[name][1] <= self.window:
            self.recent[name] = (self.recent[name][0], len(self.out))
            return self.recent[name][0]
        if name in self.loads:
            return self._fresh(name, "arg[{}][{}]".format(*self.loads[name]))
        if name in self.recomputed:
            return self._fresh(name, self.expression(self.ops[name]))
        if name in self.stored:
            return self._fresh(name, "res[{}][{}]".format(*self.stored[name]))
        return name

    def expression(self, s: _Statement) -> str:
        return re.sub(r"\{(v\d+)\}", lambda m: self.value(m.group(1)), s.text)

    def emit(self, s: _Statement) -> None:
        if s.kind == "op" and s.target not in self.recomputed:
            self.out.append(f"  {s.target}={self.expression(s)};")
            self.names.append(s.target)
            self.recent[s.target] = (s.target, len(self.out))
        elif s.kind == "store":
            stored = self.value(s.uses[0])
            self.out.append(f"  res[{s.array[0]}][{s.array[1]}]={stored};")
            if s.array[0] in self.mirrors:
                self.out.append(f"  res[{self.mirrors[s.array[0]]}][{s.array[1]}]={stored};")
            if s.uses[0] in self.ops and s.uses[0] not in self.recomputed:
                self.stored.setdefault(s.uses[0], s.array)
        elif s.kind == "return":
            self.out.append("  return 0;")


def reload_inputs(kernel: str, reuse_window: int = REUSE_WINDOW, mirrors: dict[int, int] | None = None) -> str:
    """``kernel`` (one CasADi kernel definition) in single assignment, without null-array tests
    (:func:`drop_null_tests`), each value used more than ``reuse_window`` statements after its last
    use read again (:class:`_Emitter`) instead of kept in a local; every element stored into output
    ``i`` of ``mirrors`` is also stored into ``res[mirrors[i]]`` (a second copy the caller wants).

    Valid only where the kernel's outputs overlap none of its inputs (the embedded API's IMM cycles):
    the inputs then do not change during the kernel and each output element is written once, so
    every value read again is the bits it had; the operations are CasADi's, in CasADi's order.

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
    emitter = _Emitter(_parse(body), reuse_window, mirrors or {})
    for s in _parse(body):
        emitter.emit(s)
    declared = sorted(set(emitter.names), key=lambda n: (n[0], int(n[1:])))
    declarations = ["  casadi_real " + ", ".join(declared[i:i + 12]) + ";" for i in range(0, len(declared), 12)]
    return "\n".join([*head, *declarations, *emitter.out, tail]) + "\n"
