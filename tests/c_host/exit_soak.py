"""Start many host processes that load a pythonfmu FMU and count how each one ended (none may abort at exit).

Usage::

    python tests/c_host/exit_soak.py fmus/*.fmu [--fmpy 500] [--c-host 100] [--valgrind 2] [--stop-time 0.5]

Two kinds of host, each running one FMU (the project's FMUs: pythonfmu behind the project's loader; the processes
take the FMUs given in turn) for `--stop-time` seconds and ending as a host does, with nothing done to avoid the interpreter's or the C library's exit-time code:

- fmpy: ``fmpy.simulate_fmu`` in a fresh interpreter, which frees the instance and unloads the library
  (``dlclose``: what used to corrupt the heap at exit, PythonFMU #228), then returns from ``main``;
- C host: tests/c_host/host.c (compiled here with gcc), no Python of its own: the FMU's loader starts one;
- C host under valgrind (memcheck, exit code 99 on any memory error): a heap corruption that does not abort is
  found too. Before the loader released pythonfmu's interpreter state itself, every such run reported an invalid
  write at exit while the plain processes all ended with code 0: the counts of aborts alone could not tell.

Prints per kind: how many ended with code 0 and nothing from the C library on stderr, how many were killed by a
signal (SIGABRT: glibc's "corrupted double-linked list", "free(): invalid pointer", ...), how many exited with
another code, and how many printed a heap message; the first few failures' stderr. Exit code 0 when every
process ended cleanly, 1 otherwise. `tests/test_c_host.py` runs a small version of it (20 processes).
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

HOST_SOURCE = Path(__file__).resolve().parent / "host.c"
HEAP_MESSAGES = ("corrupted", "double free", "free(): ", "malloc(): ", "munmap_chunk", "Fatal Python error",
                 "Segmentation fault", "Aborted")
"""What glibc, CPython or a shell print when a process's heap or interpreter breaks at exit."""

MEMCHECK_ERROR = 99
"""valgrind's exit code on a memory error (``--error-exitcode``)."""

FMPY_CODE = ("import sys, fmpy\n"
             "stop = float(sys.argv[2])\n"
             "result = fmpy.simulate_fmu(sys.argv[1], stop_time=stop, output_interval=0.001)\n"
             "assert len(result) == round(stop / 0.001) + 1, len(result)\n")


@dataclass
class Tally:
    """How the processes of one kind ended."""

    clean: int = 0
    signalled: dict[str, int] = field(default_factory=dict)
    exited: dict[int, int] = field(default_factory=dict)
    heap_messages: int = 0
    examples: list[str] = field(default_factory=list)

    def add(self, code: int, stderr: str) -> None:
        said = any(m in stderr for m in HEAP_MESSAGES)
        self.heap_messages += said
        if code == 0 and not said:
            self.clean += 1
            return
        if code < 0:
            name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
            self.signalled[name] = self.signalled.get(name, 0) + 1
        elif code:
            self.exited[code] = self.exited.get(code, 0) + 1
        if len(self.examples) < 3:
            self.examples.append(f"code {code}: {stderr.strip()[-600:]}")

    def line(self, kind: str, n: int) -> str:
        return (f"{kind:8s} {n:4d} processes: {self.clean} clean, killed by a signal {dict(self.signalled) or 0}, "
                f"other exit codes {dict(self.exited) or 0}, heap or interpreter messages {self.heap_messages}")


def compile_host(dest: Path) -> Path:
    """tests/c_host/host.c compiled with gcc against fmpy's FMI 2.0 headers."""
    import fmpy
    gcc = shutil.which("gcc")
    if gcc is None:
        raise SystemExit("gcc is needed to compile tests/c_host/host.c")
    command = [gcc, "-std=c11", "-O2", "-I", str(Path(fmpy.__file__).parent / "c-code"), str(HOST_SOURCE),
               "-o", str(dest), "-ldl", "-lm"]
    subprocess.run(command, check=True)
    return dest


def run_fmpy(unzipped: Path, stop: float = 0.01) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, "-c", FMPY_CODE, str(unzipped), repr(stop)], capture_output=True,
                          text=True, timeout=300)
    return proc.returncode, proc.stderr


def run_c_host(host: Path, unzipped: Path, cwd: Path, valgrind: bool = False, stop: float = 0.01) -> tuple[int, str]:
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin")}   # no Python of its own: the loader starts one
    prefix = ["valgrind", "-q", f"--error-exitcode={MEMCHECK_ERROR}"] if valgrind else []
    proc = subprocess.run([*prefix, str(host), str(unzipped), "0.001", repr(stop), "-o", "r", _first_real(unzipped)],
                          capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=600)
    return proc.returncode, proc.stderr


def _first_real(unzipped: Path) -> str:
    """The value reference of the FMU's first Real variable (modelDescription.xml), which the C host reads."""
    import xml.etree.ElementTree as ET
    root = ET.parse(unzipped / "modelDescription.xml").getroot()
    return next(v.get("valueReference") for v in root.iter("ScalarVariable") if v.find("Real") is not None)


KINDS = ("fmpy", "C host", "valgrind")


def soak(fmu: Path | list[Path], n_fmpy: int, n_c_host: int, n_valgrind: int = 0, jobs: int = 2,
         quiet: bool = False, stop: float = 0.01) -> dict[str, Tally]:
    """Run the processes (`jobs` at a time; process i of a kind runs the FMU i modulo their number, for `stop`
    seconds) and tally them per kind (`KINDS`: "valgrind" is the C host under valgrind, skipped where valgrind is
    missing)."""
    tallies = {kind: Tally() for kind in KINDS}
    fmus = [fmu] if isinstance(fmu, Path) else list(fmu)
    with tempfile.TemporaryDirectory(prefix="exit-soak-") as tmp:
        folder = Path(tmp)
        unzipped = []
        for k, one in enumerate(fmus):
            unzipped.append(folder / f"fmu{k}")
            with zipfile.ZipFile(one) as zf:
                zf.extractall(unzipped[-1])
        host = compile_host(folder / "host") if n_c_host or n_valgrind else None
        if shutil.which("valgrind") is None:
            n_valgrind = 0
        u = lambda i: unzipped[i % len(unzipped)]   # noqa: E731
        with ThreadPoolExecutor(jobs) as pool:
            jobs_ = [("valgrind", pool.submit(run_c_host, host, u(i), folder, True, stop)) for i in range(n_valgrind)]
            jobs_ += [("fmpy", pool.submit(run_fmpy, u(i), stop)) for i in range(n_fmpy)]
            jobs_ += [("C host", pool.submit(run_c_host, host, u(i), folder, False, stop)) for i in range(n_c_host)]
            for i, (kind, job) in enumerate(jobs_, 1):
                tallies[kind].add(*job.result())
                if not quiet and i % 50 == 0:
                    print(f"  {i}/{len(jobs_)} done", file=sys.stderr, flush=True)
    return tallies


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("fmu", type=Path, nargs="+",
                        help="pythonfmu FMUs built by the project (fmus/*.fmu)")
    parser.add_argument("--fmpy", type=int, default=500, help="fmpy host processes (default 500)")
    parser.add_argument("--c-host", type=int, default=100, help="C host processes (default 100)")
    parser.add_argument("--valgrind", type=int, default=2,
                        help="C host processes under valgrind (default 2; about 6 s each; none without valgrind)")
    parser.add_argument("--jobs", type=int, default=2, help="processes at a time (default 2)")
    parser.add_argument("--stop-time", type=float, default=0.5, help="seconds each process simulates (default 0.5)")
    args = parser.parse_args(argv)
    if shutil.which("valgrind") is None and args.valgrind:
        print("note: valgrind is not installed: no C host under valgrind", file=sys.stderr)
        args.valgrind = 0
    tallies = soak(args.fmu, args.fmpy, args.c_host, args.valgrind, args.jobs, stop=args.stop_time)
    counts = dict(zip(KINDS, (args.fmpy, args.c_host, args.valgrind)))
    for kind, n in counts.items():
        print(tallies[kind].line(kind, n))
        for example in tallies[kind].examples:
            print(f"    {example}")
    return 0 if all(tallies[kind].clean == n for kind, n in counts.items()) else 1


if __name__ == "__main__":
    sys.exit(main())
