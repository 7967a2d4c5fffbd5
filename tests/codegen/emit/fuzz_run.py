"""The firmware's fuzz run: the libFuzzer harness ``tests/codegen/emit/fuzz/fuzz_firmware.c`` built against
``generated/smcimm_embedded*.c`` with clang's ``-fsanitize=fuzzer,address,undefined`` and run, one
precision after the other (one process at a time: the machine is shared).

Run as ``python -m tests.codegen.emit.fuzz_run --runs N --precision both`` from the repository (``.ci/run``
runs ``--max-time 15``, docs/fuzzing.md gives the long run). ``--runs`` and ``--max-time`` are per
precision; libFuzzer's output goes to ``WORK/fuzz-PRECISION.log`` as it runs. Each precision's corpus
grows in ``WORK/corpus-PRECISION`` (``--work``, default ``build/fuzz``), seeded with the kept inputs of
``tests/codegen/emit/fuzz/corpus/PRECISION`` (every input that found a bug, replayed by
``tests/codegen/emit/test_fuzz.py``). An input that breaks the contract is written to ``WORK/crash-*``
and the run exits 1; ``--trace FILE`` replays one input with the harness's step log on stderr. A
missing clang or libFuzzer is exit 2.

One summary line per precision: inputs run, seconds, inputs per second, libFuzzer's ``cov`` (edges
covered) and ``ft`` (features) at the end, the corpus size.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPOSITORY = next(p for p in Path(__file__).resolve().parents if (p / "pyproject.toml").is_file())
HERE = Path(__file__).resolve().parent / "fuzz"
HARNESS = HERE / "fuzz_firmware.c"
CORPUS = HERE / "corpus"
GENERATED = REPOSITORY / "generated"
#: Source file and harness macro of each precision.
PRECISIONS = {
    "double": ("smcimm_embedded.c", ()),
    "single": ("smcimm_embedded_f32.c", ("-DSMCIMM_FUZZ_SINGLE",)),
}
#: -O1 as libFuzzer's documentation builds; no contraction, as the firmware's own tests build (the
#: harness's reading of the mu-sum rule then rounds as the firmware does).
FLAGS = ("-g", "-O1", "-std=c99", "-ffp-contract=off", "-fno-sanitize-recover=all")
SANITIZERS = "-fsanitize=fuzzer,address,undefined"
_STATS = re.compile(r"^#(\d+)\s+\w+\s+cov: (\d+) ft: (\d+) corp: (\d+)", re.MULTILINE)


@dataclass(frozen=True)
class FuzzResult:
    """One precision's run: ``runs`` inputs in ``seconds``; ``cov``/``ft`` libFuzzer's last counts;
    ``crashes`` the inputs written that break the contract."""

    precision: str
    runs: int
    seconds: float
    cov: int
    ft: int
    corpus: int
    crashes: tuple[Path, ...]

    def line(self) -> str:
        rate = self.runs / self.seconds if self.seconds > 0 else 0.0
        verdict = (
            f"{len(self.crashes)} CRASH(ES): " + " ".join(map(str, self.crashes)) if self.crashes else "ok"
        )
        return (
            f"{self.precision}: {self.runs:,} inputs in {self.seconds:.0f} s ({rate:,.0f}/s), "
            f"cov {self.cov}, ft {self.ft}, corpus {self.corpus}: {verdict}"
        )


def build(precision: str, work: Path, *, trace: bool = False) -> Path:
    """The harness of ``precision`` compiled into ``work``; a :class:`FileNotFoundError` without clang."""
    clang = shutil.which("clang")
    if clang is None:
        raise FileNotFoundError("clang not found (Debian: apt-get install clang)")
    source, macros = PRECISIONS[precision]
    work.mkdir(parents=True, exist_ok=True)
    binary = work / f"fuzz_{precision}{'_trace' if trace else ''}"
    command = [
        clang,
        *FLAGS,
        SANITIZERS,
        *macros,
        *(["-DSMCIMM_FUZZ_TRACE"] if trace else []),
        f"-I{GENERATED}",
        str(HARNESS),
        str(GENERATED / source),
        "-lm",
        "-o",
        str(binary),
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"building the {precision} harness failed:\n{done.stderr}")
    return binary


def run(precision: str, work: Path, *, runs: int | None, max_time: float | None) -> FuzzResult:
    """Build and run one precision's harness (``runs`` inputs, or for ``max_time`` seconds)."""
    binary = build(precision, work)
    corpus = work / f"corpus-{precision}"
    corpus.mkdir(parents=True, exist_ok=True)
    seeds = CORPUS / precision
    before = set(work.glob("crash-*"))
    options = [f"-runs={runs}"] if runs is not None else []
    options += [f"-max_total_time={int(max_time)}"] if max_time is not None else []
    command = [
        str(binary),
        *options,
        "-print_final_stats=1",
        "-timeout=10",
        "-rss_limit_mb=2048",
        f"-artifact_prefix={work}/",
        str(corpus),
        *([str(seeds)] if seeds.is_dir() else []),
    ]
    log = work / f"fuzz-{precision}.log"  # libFuzzer's progress lines, as they come
    start = time.monotonic()
    with log.open("w") as stream:
        done = subprocess.run(command, stdout=stream, stderr=subprocess.STDOUT, check=False)
    seconds = time.monotonic() - start
    output = log.read_text(errors="replace")
    stats = _STATS.findall(output)
    executed = re.search(r"stat::number_of_executed_units:\s*(\d+)", output)
    n, cov, ft, corp = (int(v) for v in stats[-1]) if stats else (0, 0, 0, 0)
    crashes = tuple(sorted(set(work.glob("crash-*")) - before))
    if done.returncode != 0 and not crashes:
        raise RuntimeError(f"the {precision} fuzz run failed (exit {done.returncode}):\n{output[-3000:]}")
    return FuzzResult(precision, int(executed.group(1)) if executed else n, seconds, cov, ft, corp, crashes)


def trace(precision: str, work: Path, path: Path) -> int:
    """Replay ``path`` on the tracing build of ``precision``: its step log on stderr; the exit status."""
    binary = build(precision, work, trace=True)
    return subprocess.run([str(binary), str(path)], check=False).returncode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tests.codegen.emit.fuzz_run", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--runs", type=int, help="inputs per precision")
    parser.add_argument("--max-time", type=float, help="seconds per precision")
    parser.add_argument("--precision", choices=["both", *PRECISIONS], default="both")
    parser.add_argument("--work", type=Path, default=REPOSITORY / "build" / "fuzz")
    parser.add_argument("--trace", type=Path, help="replay one input with the step log")
    args = parser.parse_args(argv)
    precisions = list(PRECISIONS) if args.precision == "both" else [args.precision]
    try:
        if args.trace is not None:
            return max(trace(p, args.work, args.trace) for p in precisions)
        if args.runs is None and args.max_time is None:
            parser.error("give --runs or --max-time")
        results = [run(p, args.work, runs=args.runs, max_time=args.max_time) for p in precisions]
    except FileNotFoundError as error:
        print(f"fuzz_run: {error}", file=sys.stderr)
        return 2
    for result in results:
        print(result.line())
    total = sum(r.runs for r in results)
    print(f"total: {total:,} inputs in {sum(r.seconds for r in results):.0f} s")
    return 1 if any(r.crashes for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
