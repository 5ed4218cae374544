"""The master's own time per tick, in this checkout and in another one, run alternately in fresh interpreters.

Usage::

    python -m orchestration.bench.master_share [--against SRC] [--levels kinematic,dynamic,motor]
        [--stop-time 20] [--rounds 3] [--fmu-dir DIR]

For each level of paper-tracking-2 at its default rates: `run_system` (`timing=True`), best of 3 runs per
interpreter, in ``--rounds`` alternating rounds of: this checkout (a run of pythonfmu FMUs: not supervised, the
loop without call marks), this checkout with ``supervised=True`` (the master in a process of its own, a call
code stored before each call), and, with ``--against``, the checkout whose source root is SRC (put first on
``PYTHONPATH``; e.g. ``git worktree add /tmp/old <commit>``). Printed per level and variant: the master's
seconds per tick outside FMU calls (``(wall - FMU) / ticks``, best over the rounds), its share of the loop's wall
time (`CosimResult.overhead`), and the ratio of each to the first variant's. The FMUs are the same for every
variant (``--fmu-dir``, default the project's). Numbers only; the machine is shared, so compare ratios from one
sitting.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, sys
from pathlib import Path
try:
    from orchestration.compiled import use_model_math
    use_model_math("auto")          # as the command line does first: the compiled model math if built
except ImportError:                 # an older checkout: importing its analysis chose the compiled model math
    import orchestration.analysis
import modelmath.blocks
math_mode = "compiled" if not modelmath.blocks.__file__.endswith(".py") else "python"
from orchestration.engine.master import run_system
from orchestration.runspec import RunOptions, resolve_run
level, stop, fmu_dir, supervised = sys.argv[1], float(sys.argv[2]), sys.argv[3] or None, sys.argv[4] == "1"
resolved = resolve_run("paper-tracking-2", RunOptions(level=level, stop_time=stop,
                                                      fmu_dir=Path(fmu_dir) if fmu_dir else None))
kwargs = {"supervised": True} if supervised else {}
best = None
for _ in range(3):
    res = run_system(resolved.system, **kwargs)
    assert res.success, res.message
    ticks = round((resolved.system.stop_time - resolved.system.start_time) / res.base_step)
    got = ((res.wall_seconds - res.fmu_seconds) / ticks, res.overhead)
    best = got if best is None or got[0] < best[0] else best
print(json.dumps({"per_tick": best[0], "share": best[1], "source": __import__("orchestration").__file__,
                  "math": math_mode}))
"""


def _run(source: Path | None, level: str, stop: float, fmu_dir: str, supervised: bool) -> dict:
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(source), env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", CHILD, level, repr(stop), fmu_dir, "1" if supervised else "0"],
                          capture_output=True, text=True, env=env, cwd=source or Path.cwd())
    if proc.returncode != 0:
        raise SystemExit(f"{level} ({source or 'this checkout'}): {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", type=Path, help="source root of another checkout to compare with")
    parser.add_argument("--levels", default="kinematic,dynamic,motor")
    parser.add_argument("--stop-time", type=float, default=20.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--fmu-dir", default="")
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parents[2]
    variants = [("this checkout", here, False), ("this, supervised", here, True)]
    if args.against is not None:
        variants.insert(0, (f"against {args.against}", args.against.resolve(), False))
    print(f"master time per tick outside FMU calls, paper-tracking-2, {args.stop_time:g} s simulated, best of "
          f"3 runs x {args.rounds} alternating rounds")
    for level in args.levels.split(","):
        best: dict[str, dict] = {}
        for _ in range(args.rounds):
            for name, source, supervised in variants:
                got = _run(source, level, args.stop_time, args.fmu_dir, supervised)
                if name not in best or got["per_tick"] < best[name]["per_tick"]:
                    best[name] = got
        first = best[variants[0][0]]
        for name, _, _ in variants:
            b = best[name]
            print(f"  {level:10s} {name:34s} {b['math']:8s} {1e9 * b['per_tick']:8.1f} ns/tick  share "
                  f"{100 * b['share']:5.1f}%  "
                  f"x{b['per_tick'] / first['per_tick']:.3f} per tick, x{b['share'] / first['share']:.3f} share",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
