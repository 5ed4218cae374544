"""Declared once: a new controller parameter needs one field in modelmath/params.py.

The walk-through of docs/adding-a-parameter.md, done on a copy of components/: add ONE field
(with unit, description and default) to KinematicGains, build the KinematicController FMU from
the copy in a fresh interpreter, and find the parameter in the FMU's modelDescription.xml (unit,
start) and in the analysis' `component_system(...)` params (run against the copy in a
subprocess, so this process never imports the edited modelmath).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import fmpy
import pytest

ROOT = Path(__file__).resolve().parents[1]

NEW_FIELD = '''    k_new: float = param(0.75, "1/s", "test gain added by tests/test_declared_once.py")
'''
ANCHOR = '''    phi: float = param(0.0, "rad", "oscillator phase phi of (109), in (-pi, pi]")
'''

ANALYSIS = """
import json, sys
from orchestration.analysis import systems
from orchestration.check.case import record
import modelmath
sys_ = systems.component_system("KinematicController", "kinematic", {"k_new": 0.5})
default = systems.component_system("KinematicController", "kinematic")
print(json.dumps({"modelmath": modelmath.__file__, "params": dict(sys_.params),
                  "default": default.params["k_new"], "record": record("KinematicController", {"k_new": 0.5}).k_new}))
"""


@pytest.mark.fmu
def test_one_field_adds_the_parameter_to_fmu_and_analysis(tmp_path):
    project = tmp_path / "project"
    shutil.copytree(ROOT / "components", project / "components",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", project / "pyproject.toml")
    params = project / "components" / "modelmath" / "params.py"
    text = params.read_text()
    assert text.count(ANCHOR) == 1, "the walk-through's anchor line in KinematicGains moved"
    params.write_text(text.replace(ANCHOR, ANCHOR + NEW_FIELD))

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    dest = tmp_path / "fmus"
    build = subprocess.run([sys.executable, str(project / "components" / "build.py"), str(dest),
                            "KinematicController"], capture_output=True, text=True, env=env)
    assert build.returncode == 0, build.stderr[-3000:]
    md = fmpy.read_model_description(dest / "KinematicController.fmu")
    var = {v.name: v for v in md.modelVariables}["k_new"]
    assert (var.causality, var.type, var.unit, float(var.start)) == ("parameter", "Real", "1/s", 0.75)
    assert var.description == "[1/s] test gain added by tests/test_declared_once.py"

    env["PYTHONPATH"] = os.pathsep.join([str(project / "components"), str(ROOT)])
    run = subprocess.run([sys.executable, "-c", ANALYSIS], capture_output=True, text=True, env=env,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["modelmath"].startswith(str(project))
    assert out["params"]["k_new"] == 0.5 and out["default"] == 0.75 and out["record"] == 0.5
