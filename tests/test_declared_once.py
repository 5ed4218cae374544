"""Declared once: a new controller parameter is one field in modelmath/params.py, its line in the native copy the
compiled laws read (modelmath/records.py, held to the field list by the first test here), and its use in a law.

The walk-through of docs/adding-a-parameter.md, done on a copy of components/: add ONE field (with unit,
description and default) to KinematicGains, see the native copy's check name what is missing, add the field to
the copy, use it in the law (98), build the FMUs from the copy in a fresh interpreter, and find the parameter
in the KinematicController's modelDescription.xml (unit, start), in the listing of `ssmr-cosim list`, in the
FMU's outputs (the law's term moves them by exactly the value set) and in the analysis' `component_system(...)`
(its params, and its outputs moved the same), each run against the copy in a subprocess, so this process
never imports the edited modelmath.
"""
from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NATIVE = {"PlantParams": "PlantConstants", "KinematicGains": "KinematicConstants", "DynamicGains": "DynamicConstants"}
"""Each params record the laws read through a native copy (modelmath.records), and that copy."""


def record_differences(modelmath: Path) -> list[str]:
    """How the native copies of modelmath/records.py differ from their records' fields in modelmath/params.py,
    read from the sources (the compiled module keeps no annotations): a field without an attribute, an
    attribute that is neither a field nor a property of the record (alpha0, theta0), an attribute that
    ``__init__`` does not set from the record's attribute of the same name. Empty when they agree."""
    def classes(path: Path) -> dict[str, ast.ClassDef]:
        return {n.name: n for n in ast.parse(path.read_text()).body if isinstance(n, ast.ClassDef)}

    params, records = classes(modelmath / "params.py"), classes(modelmath / "records.py")
    out = []
    for record, copy in NATIVE.items():
        fields = [n.target.id for n in params[record].body if isinstance(n, ast.AnnAssign)]
        properties = {n.name for n in params[record].body if isinstance(n, ast.FunctionDef)
                      and any(isinstance(d, ast.Name) and d.id == "property" for d in n.decorator_list)}
        declared = [n.target.id for n in records[copy].body if isinstance(n, ast.AnnAssign)]
        init = next(n for n in records[copy].body if isinstance(n, ast.FunctionDef) and n.name == "__init__")
        source = init.args.args[1].arg
        copied = set()
        for node in ast.walk(init):
            if isinstance(node, ast.Assign):
                targets = node.targets[0].elts if isinstance(node.targets[0], ast.Tuple) else [node.targets[0]]
                values = node.value.elts if isinstance(node.value, ast.Tuple) else [node.value]
                for t, v in zip(targets, values):
                    if (isinstance(t, ast.Attribute) and isinstance(v, ast.Attribute) and t.attr == v.attr
                            and isinstance(v.value, ast.Name) and v.value.id == source):
                        copied.add(t.attr)
        out += [f"records.py: {copy} has no attribute for {record}.{f} (add `{f}: <type>` and copy it in "
                "__init__)" for f in fields if f not in declared]
        out += [f"records.py: {copy}.{a} is neither a field nor a property of {record}" for a in declared
                if a not in fields and a not in properties]
        out += [f"records.py: {copy}.__init__ does not set {a} from {source}.{a}" for a in declared if a not in copied]
    return out


def test_the_native_copies_hold_exactly_their_records_fields():
    """The compiled laws read every gain from a native copy whose attributes mypyc must see declared: this is
    the test that fails when a field is added to (or removed from) a record and not to its copy."""
    assert record_differences(ROOT / "components" / "modelmath") == []


NEW_FIELD = '''    k_new: float = param(0.0, "1/s", "test gain added by tests/test_declared_once.py")
'''
ANCHOR = '''    phi: float = param(0.0, "rad", "oscillator phase phi of (109), in (-pi, pi]")
'''
COPY_ANCHOR = '''        self.alpha0 = k.alpha0
'''
COPY_FIELD = '''        self.k_new = k.k_new
'''
LAW = '''    return LawTerms(g, om1, u_a, (u_a[0] - kc.k2 * z1, u_a[1] - kc.k2 * z2), d)
'''
LAW_NEW = '''    return LawTerms(g, om1, u_a, (u_a[0] - kc.k2 * z1 + kc.k_new, u_a[1] - kc.k2 * z2), d)
'''

FMU = """
import json, sys, fmpy, fmpy.fmi1
fmpy.fmi1._FMU.freeLibrary = lambda self: None   # pythonfmu 0.7 corrupts the heap when unloaded (conftest)
out = {}
for k_new in (0.0, 0.5):
    res = fmpy.simulate_fmu(sys.argv[1], stop_time=0.01, output_interval=0.01, start_values={"k_new": k_new},
                            output=["u_d1", "u_d2"])
    out[str(k_new)] = [float(res["u_d1"][0]), float(res["u_d2"][0])]
print(json.dumps(out))
"""

ANALYSIS = """
import json, sys
import numpy as np
from orchestration.analysis import systems as S
from orchestration.check.case import record
import modelmath, orchestration
def ud(params):
    system = S.component_system("KinematicController", "kinematic", params)
    u = np.linspace(0.1, 0.5, system.ninputs)
    y = system.output(1.0, np.full(system.nstates, 0.3), u)
    at = [system.output_labels.index(name) for name in ("u_d1", "u_d2")]
    return [float(y[i]) for i in at], dict(system.params)
moved, params = ud({"k_new": 0.5})
default, default_params = ud({})
print(json.dumps({"modelmath": modelmath.__file__, "orchestration": orchestration.__file__, "params": params, "default": default_params["k_new"],
                  "record": record("KinematicController", {"k_new": 0.5}).k_new, "moved": moved, "unmoved": default}))
"""


def _copy_with_field(tmp_path: Path) -> Path:
    project = tmp_path / "project"
    for folder in ("components", "orchestration"):     # the orchestration too: it checks the FMUs' stamps against
        shutil.copytree(ROOT / folder, project / folder, ignore=shutil.ignore_patterns("__pycache__"))  # its sources
    shutil.copy(ROOT / "pyproject.toml", project / "pyproject.toml")
    params = project / "components" / "modelmath" / "params.py"
    text = params.read_text()
    assert text.count(ANCHOR) == 1, "the walk-through's anchor line in KinematicGains moved"
    params.write_text(text.replace(ANCHOR, ANCHOR + NEW_FIELD))
    return project


@pytest.mark.fmu
def test_one_field_its_copy_and_its_law_reach_the_fmu_the_listing_and_the_analysis(tmp_path):
    project = _copy_with_field(tmp_path)
    modelmath = project / "components" / "modelmath"
    # the field alone: the native copy's check names what is missing, and where
    assert record_differences(modelmath) == [
        "records.py: KinematicConstants has no attribute for KinematicGains.k_new (add `k_new: <type>` and copy "
        "it in __init__)"]
    records = modelmath / "records.py"
    text = records.read_text()
    assert text.count(COPY_ANCHOR) == 1 and text.count("    alpha0: float\n") == 1
    records.write_text(text.replace(COPY_ANCHOR, COPY_ANCHOR + COPY_FIELD)
                       .replace("    alpha0: float\n", "    alpha0: float\n    k_new: float\n"))
    assert record_differences(modelmath) == []
    law = modelmath / "kinematic_law.py"
    assert law.read_text().count(LAW) == 1, "the walk-through's line of the law (98) moved"
    law.write_text(law.read_text().replace(LAW, LAW_NEW))

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SSMR_COSIM_FMU_DIR")}
    dest = tmp_path / "fmus"
    build = subprocess.run([sys.executable, str(project / "components" / "build.py"), str(dest),
                            "--compiled-cache", str(tmp_path / "compiled")], capture_output=True, text=True, env=env)
    assert build.returncode == 0, build.stderr[-3000:]
    import fmpy
    md = fmpy.read_model_description(dest / "KinematicController.fmu")
    var = {v.name: v for v in md.modelVariables}["k_new"]
    assert (var.causality, var.type, var.unit, float(var.start)) == ("parameter", "Real", "1/s", 0.0)
    assert var.description == "[1/s] test gain added by tests/test_declared_once.py"

    run = subprocess.run([sys.executable, "-c", FMU, str(dest / "KinematicController.fmu")], capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    fmu = json.loads(run.stdout.strip().splitlines()[-1])
    assert fmu["0.5"][0] == pytest.approx(fmu["0.0"][0] + 0.5, rel=0, abs=1e-12) and fmu["0.5"][1] == fmu["0.0"][1]

    env["PYTHONPATH"] = os.pathsep.join([str(project / "components"), str(project)])
    listing = subprocess.run([sys.executable, "-m", "orchestration.cli", "--fmu-dir", str(dest), "list",
                              "--no-build"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert listing.returncode == 0, listing.stderr[-3000:]
    lines = [line.split() for line in listing.stdout.splitlines() if " k_new " in line]
    assert lines == [["parameter", "Real", "k_new", "[1/s]", "test", "gain", "added", "by",
                      "tests/test_declared_once.py"]]

    run = subprocess.run([sys.executable, "-c", ANALYSIS], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["modelmath"].startswith(str(project)) and out["orchestration"].startswith(str(project))
    assert out["params"]["k_new"] == 0.5 and out["default"] == 0.0 and out["record"] == 0.5
    assert out["moved"][0] == pytest.approx(out["unmoved"][0] + 0.5, rel=0, abs=1e-12)
    assert out["moved"][1] == out["unmoved"][1]
