"""Statement-level rewrites of the firmware kernels (CasADi's SX C) for a small register file.

CasADi writes a kernel as straight-line statements over a few reused locals: ``aK=arg[i]? arg[i][j] :
0;`` (a load), ``aK=<expression of locals>;`` and ``if (res[i]!=0) res[i][j]=aK;`` (a store), and it
loads each input element once, at the point of the output that needs it first. The update step then
keeps every old estimate and covariance live until the last mode's mixing reads it, about 90 values
against the 16 double registers of a Cortex-M7, and the compiler spills most of them. The kernels
are parsed into single-assignment statements and written out again with these changes:

* CasADi's tests for null arrays are dropped: the embedded API passes every ``arg`` and ``res`` array
  (never a null pointer); they compile to nothing once a kernel is inlined where the arrays are
  known, but not where they come from pointer arguments.
* :func:`merge_selections`: CasADi has no two-sided selection; it writes ``if_else(c, x, y)`` as
  ``(c?x:0)+(!c?y:0)``, two selections, a negation and a sum, which the kernels write as ``c?x:y``.
  The two differ only where the selected value is -0, which CasADi's sum with +0 makes +0. The
  graphs' selections (the innovation distance or infinity, the likelihood-weighted or the
  Markov-predicted mode probability, the estimate or the measurement in the law) select -0 only
  from a -0 input (a measurement, tuning value or mode probability of -0): the results are then
  the same up to the sign of a zero.
* :func:`reload_inputs` (the IMM cycles only): where a value is used more than ``reuse_window``
  statements after its last use, it is read again instead of being kept in a local, if that costs
  about one instruction: an input element is loaded again, a one-instruction operation of input
  elements (a difference of two old estimates, a transition probability times a mode probability)
  is computed again, and an output already stored is loaded back. Valid only where the kernel's
  outputs overlap none of its inputs (the embedded API's IMM cycles, which read one state bank and
  write the other): the inputs then do not change during the kernel, and every value read again has
  the bits it had.

Locals are ``v<n>`` (``l<n>`` for values read again); the operations and their order are CasADi's,
apart from the merged selections.
"""

from __future__ import annotations

import itertools
import re
from collections import Counter
from dataclasses import dataclass, replace

__all__ = [
    "KernelRewriteError",
    "merge_selections",
    "merged_kernel",
    "reload_inputs",
    "check_reads_before_writes",
    "REUSE_WINDOW",
]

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
_SUM = re.compile(r"\(\{(v\d+)\}\+\{(v\d+)\}\)")
_SELECT_OR_ZERO = re.compile(r"\(\{(v\d+)\}\?\{(v\d+)\}:0\)")


class KernelRewriteError(RuntimeError):
    """A kernel statement is not of a form CasADi emits."""


@dataclass(frozen=True)
class _Statement:
    kind: str  # "load", "op", "store" or "return"
    target: str  # the SSA name defined ("" for a store or the return)
    array: tuple  # (i, j) of arg[i][j] or res[i][j]; () for an op
    text: str  # op: the expression with {name} for each SSA operand
    uses: tuple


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
            statements.append(
                _Statement("store", "", (int(match.group(1)), int(match.group(2))), "", (value,))
            )
        elif line == "  return 0;":
            statements.append(_Statement("return", "", (), "", ()))
        elif match := _ASSIGN.match(line):
            expression = _LOCAL.sub(operand, match.group(2))
            statements.append(
                _Statement("op", name, (), expression, tuple(re.findall(r"\{(v\d+)\}", expression)))
            )
            current[match.group(1)] = name
        else:
            raise KernelRewriteError(f"unexpected kernel statement {line.strip()!r}")
    return statements


def merge_selections(statements: list[_Statement]) -> list[_Statement]:
    """``statements`` with each ``(c?x:0)+(!c?y:0)`` whose two halves are used only by the sum written
    as ``c?x:y`` (the halves, and the negation once nothing else reads it, dropped)."""
    ops = {s.target: s for s in statements if s.kind == "op"}
    uses = Counter(u for s in statements for u in s.uses)
    merged, dropped, negations = {}, set(), set()
    for s in statements:
        halves = _SUM.fullmatch(s.text) if s.kind == "op" else None
        if not halves or any(uses[h] != 1 or h not in ops for h in halves.groups()):
            continue
        selects = [_SELECT_OR_ZERO.fullmatch(ops[h].text) for h in halves.groups()]
        if not all(selects):
            continue
        for first, second in (selects, selects[::-1]):
            (condition, x), (negation, y) = first.groups(), second.groups()
            if negation in ops and ops[negation].text == f"(!{{{condition}}})":
                merged[s.target] = replace(
                    s, text=f"({{{condition}}}?{{{x}}}:{{{y}}})", uses=(condition, x, y)
                )
                dropped.update(halves.groups())
                uses[negation] -= 1
                negations.add(negation)
                break
    dropped |= {negation for negation in negations if uses[negation] == 0}
    return [merged.get(s.target, s) for s in statements if not (s.kind == "op" and s.target in dropped)]


class _Emitter:
    """Emits statements in order, reading each value from a local while it was last used within the
    window, and otherwise re-reading it: an input element by loading it again, a one-instruction
    operation of inputs (:data:`_CHEAP`) by computing it again, a stored output by loading it back."""

    def __init__(self, statements: list[_Statement], reuse_window: int | None, mirrors: dict[int, int]):
        self.window, self.out, self.names, self.counter = reuse_window, [], [], itertools.count()
        self.mirrors = mirrors
        self.loads = {s.target: s.array for s in statements if s.kind == "load"}
        self.ops = {s.target: s for s in statements if s.kind == "op"}
        self.recomputed = {
            s.target
            for s in statements
            if s.kind == "op" and s.uses and _CHEAP.fullmatch(s.text) and all(u in self.loads for u in s.uses)
        }
        self.stored, self.recent, self.written = {}, {}, set()

    def _fresh(self, name: str, text: str) -> str:
        local = f"l{next(self.counter)}"
        self.names.append(local)
        self.out.append(f"  {local}={text};")
        self.recent[name] = (local, len(self.out))
        return local

    def value(self, name: str) -> str:
        """The C name that holds ``name`` at this point of the output."""
        if name in self.recent and (
            self.window is None or len(self.out) - self.recent[name][1] <= self.window
        ):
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
            if s.array in self.written:
                raise KernelRewriteError(
                    f"res[{s.array[0]}][{s.array[1]}] stored twice: a value loaded back "
                    "from it could be the first one"
                )
            self.written.add(s.array)
            stored = self.value(s.uses[0])
            self.out.append(f"  res[{s.array[0]}][{s.array[1]}]={stored};")
            if s.array[0] in self.mirrors:
                self.out.append(f"  res[{self.mirrors[s.array[0]]}][{s.array[1]}]={stored};")
            if s.uses[0] in self.ops and s.uses[0] not in self.recomputed:
                self.stored.setdefault(s.uses[0], s.array)
        elif s.kind == "return":
            self.out.append("  return 0;")


def check_reads_before_writes(kernel: str, pairs: list[tuple[int, int]], name: str) -> None:
    """Raise :class:`KernelRewriteError` unless, for each ``(output, input)`` index pair, every read of
    ``arg[input]`` in the kernel's C text comes before the first write of ``res[output]``: then the
    caller may pass one array as both (the rewrites move loads to their first use, so the order is
    checked on the text that is compiled)."""
    lines = kernel.split("\n")
    for output, input_ in pairs:
        reads = [k for k, line in enumerate(lines) if f"arg[{input_}][" in line.split("=", 1)[-1]]
        writes = [k for k, line in enumerate(lines) if line.lstrip().startswith(f"res[{output}][")]
        if reads and writes and reads[-1] > writes[0]:
            raise KernelRewriteError(
                f"{name}: res[{output}] is written (line {writes[0]}) before the last read "
                f"of arg[{input_}] (line {reads[-1]}); they cannot share an array"
            )


def merged_kernel(kernel: str) -> str:
    """``kernel`` in single assignment with its two-sided selections merged (:func:`merge_selections`)
    and without null-array tests, every value kept in its local (inputs loaded where first used: an
    output that shares an input's array needs :func:`check_reads_before_writes`)."""
    return reload_inputs(kernel, reuse_window=None)


def reload_inputs(
    kernel: str, reuse_window: int | None = REUSE_WINDOW, mirrors: dict[int, int] | None = None
) -> str:
    """``kernel`` (one CasADi kernel definition) in single assignment, without null-array tests, its
    two-sided selections merged (:func:`merge_selections`), each value used more than
    ``reuse_window`` statements after its last use read again (:class:`_Emitter`; None: never)
    instead of kept in a local; every element stored into output ``i`` of ``mirrors`` is also stored
    into ``res[mirrors[i]]`` (a second copy the caller wants).

    With a window, valid only where the kernel's outputs overlap none of its inputs (the IMM cycles):
    the inputs then do not change during the kernel and each output element is written once, so
    every value read again is the bits it had; the operations are CasADi's, in CasADi's order (the
    merged selections aside).

    Raises
    ------
    KernelRewriteError
        A statement is not of the forms CasADi emits, a local is read before it is assigned, or an
        output element is stored twice.
    """
    lines = kernel.rstrip("\n").split("\n")
    head, tail = (lines[:2] if lines[0].startswith("/*") else lines[:1]), lines[-1]
    body = [line for line in lines[len(head) : -1] if not _DECLARATION.match(line)]
    if tail != "}":
        raise KernelRewriteError("a kernel definition ends with its closing brace")
    statements = merge_selections(_parse(body))
    emitter = _Emitter(statements, reuse_window, mirrors or {})
    for s in statements:
        emitter.emit(s)
    declared = sorted(set(emitter.names), key=lambda n: (n[0], int(n[1:])))
    # One declaration per statement (MISRA C:2012's checker reads a declarator list as the comma
    # operator, rule 12.3); six to a line, the same locals in the same order.
    declarations = [
        "  " + " ".join(f"casadi_real {name};" for name in declared[i : i + 6])
        for i in range(0, len(declared), 6)
    ]
    return "\n".join([*head, *declarations, *emitter.out, tail]) + "\n"
