"""``ssmr-cosim bench --markdown``: one bench run as a dated Markdown record (docs/measurements.md).

The bench's parts add each number they print to a `Record` (`Record.add`); `markdown` writes the record with
where and when it was taken (date, commit, machine, load, versions) and what the bench printed, so every ratio
in it comes from the one run.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Record", "Number", "machine", "commit", "markdown", "Tee"]

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Number:
    """One number of the bench: its part (``levels``, ``per-FMU step``, ...), what it is, its value and unit."""

    part: str
    what: str
    value: float
    unit: str = ""
    note: str = ""


@dataclass
class Record:
    """The numbers of one bench run, in the order they were printed."""

    numbers: list[Number] = field(default_factory=list)

    def add(self, part: str, what: str, value: float, unit: str = "", note: str = "") -> None:
        self.numbers.append(Number(part, what, float(value), unit, note))


class Tee:
    """A text stream that keeps what is written and passes it on to `echo` (the bench's progress stays visible)."""

    def __init__(self, echo) -> None:
        self.parts: list[str] = []
        self.echo = echo

    def write(self, text: str) -> int:
        self.parts.append(text)
        self.echo.write(text)
        return len(text)

    def flush(self) -> None:
        self.echo.flush()

    def getvalue(self) -> str:
        return "".join(self.parts)


def commit() -> str:
    """The checkout's commit (``abc1234``, ``+ uncommitted changes`` when the tree differs), or why none."""
    try:
        sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"
    return sha + (" + uncommitted changes" if dirty else "")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 2**20
    except (OSError, ValueError, IndexError):
        pass
    return float("nan")


def _versions() -> str:
    from importlib.metadata import PackageNotFoundError, version
    out = []
    for name in ("fmpy", "pythonfmu", "numpy", "scipy", "control", "libcosimpy"):
        try:
            out.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            out.append(f"{name} not installed")
    return ", ".join(out)


def machine() -> dict[str, str]:
    """Where the bench runs: CPU, cores, memory, system, Python and package versions."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"machine": f"{_cpu()}, {os.cpu_count()} cores ({usable} usable), {_memory_gib():.0f} GiB",
            "system": f"{platform.system()} {platform.release()}",
            "Python": f"{platform.python_implementation()} {platform.python_version()}",
            "packages": _versions()}


def _load() -> str:
    try:
        return "{:.2f}, {:.2f}, {:.2f}".format(*os.getloadavg())
    except OSError:
        return "unknown"


def _fmt(n: Number) -> str:
    v = n.value
    text = f"{v:.3g}" if abs(v) < 1e4 else f"{v:.0f}"
    return f"{text} {n.unit}".strip()


def markdown(record: Record, printed: str, *, command: str, started: float, load_before: str,
             math_mode: str) -> str:
    """The record as a Markdown page: the run's facts, every number in a table, what the bench printed."""
    facts = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(started)),
             "commit": commit(), **machine(), "model math": math_mode,
             "load average (1, 5, 15 min)": f"{load_before} at the start, {_load()} at the end",
             "duration": f"{time.time() - started:.0f} s", "command": f"`{command}`"}
    lines = ["# Measurements", "",
             "One run of `ssmr-cosim bench`, written by `ssmr-cosim bench --markdown > docs/measurements.md`: the "
             "only place of the project where timings live (the other pages link here). Every ratio below comes "
             "from this one run; on a shared machine wall times swing with the load, ratios within one run much "
             "less. What each part measures and how to read it: [benchmarks.md](benchmarks.md).", "",
             "| | |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in facts.items()]
    part = None
    for n in record.numbers:
        if n.part != part:
            part = n.part
            lines += ["", f"## {part}", "", "| what | value | note |", "|---|---|---|"]
        lines.append(f"| {n.what} | {_fmt(n)} | {n.note} |")
    lines += ["", "## What the bench printed", "", "```text", printed.rstrip(), "```", ""]
    return "\n".join(lines)


def run_markdown(run, *, command: str | None = None) -> int:
    """Run `run(record)` (the bench, printing as it goes) with its output kept, then print the record.

    The bench's own lines go to stderr meanwhile, so ``> docs/measurements.md`` receives the record only.
    Returns `run`'s exit code.
    """
    from ..compiled import mode
    started, load_before = time.time(), _load()
    math_mode = "compiled (mypyc)" if mode() == "compiled" else "pure Python"
    record, tee = Record(), Tee(sys.stderr)
    stdout, sys.stdout = sys.stdout, tee
    try:
        code = run(record)
    finally:
        sys.stdout = stdout
    print(markdown(record, tee.getvalue(), command=command or " ".join(["ssmr-cosim", *sys.argv[1:]]),
                   started=started, load_before=load_before, math_mode=math_mode))
    return code
