"""The per-process FMU extraction cache (`orchestration.engine.unzip`) as the master uses it."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from orchestration.engine import unzip
from orchestration.engine.master import run_system
from orchestration.engine.system import Instance, System

from conftest import TFMU_SOURCES, build_fmu_fresh

pytestmark = pytest.mark.fmu


def _run(instances, stop: float = 0.05):
    return run_system(System(instances=tuple(instances), connections=(), stop_time=stop)).check()


def test_runs_of_one_archive_share_one_folder_and_two_instances_work(tfmu):
    a = Instance(name="a", fmu=tfmu["integrator"], step=0.01, parameters={"x0": 0.0, "u": 1.0})
    b = Instance(name="b", fmu=tfmu["integrator"], step=0.01, parameters={"x0": 10.0, "u": -2.0})
    first = _run([a, b])
    folder = unzip.extracted(tfmu["integrator"])
    before = unzip.cached_folders()
    second = _run([a, b])
    assert unzip.cached_folders() == before                  # nothing extracted again
    assert Path(folder, "modelDescription.xml").is_file()    # the folder outlives the runs
    assert first.frame.equals(second.frame)
    np.testing.assert_allclose(second.frame["a.x"].iloc[-1], 0.05, rtol=1e-12)
    np.testing.assert_allclose(second.frame["b.x"].iloc[-1], 10.0 - 2 * 0.05, rtol=1e-12)


def test_a_rebuilt_archive_is_not_served_stale(tmp_path):
    """Rebuilding an FMU at the same path between two runs of one process runs the new build."""
    src = tmp_path / "v2" / "tfmu_gain.py"
    src.parent.mkdir()
    text = (TFMU_SOURCES / "tfmu_gain.py").read_text()
    assert "lambda: self.k * self.u" in text
    src.write_text(text.replace("lambda: self.k * self.u", "lambda: 3.0 * self.k * self.u"))
    dest = tmp_path / "fmus"
    fmu = build_fmu_fresh(TFMU_SOURCES / "tfmu_gain.py", dest)
    gain = Instance(name="g", fmu=fmu, step=0.01, parameters={"k": 2.0, "u": 1.5})
    assert _run([gain]).frame["g.y"].iloc[-1] == pytest.approx(3.0)
    first_folder = unzip.extracted(fmu)
    rebuilt = build_fmu_fresh(src, tmp_path / "v2out")
    shutil.copyfile(rebuilt, fmu)                            # the same path, new contents
    assert _run([gain]).frame["g.y"].iloc[-1] == pytest.approx(9.0)
    assert unzip.extracted(fmu) != first_folder
