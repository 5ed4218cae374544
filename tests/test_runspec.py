"""orchestration.runspec: one resolution of a run, for a scenario and for a plain system file alike."""
from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import pytest

from orchestration.engine.errors import ConfigError
from orchestration.runspec import SYSTEM_LEVEL, RunOptions, is_system_file, resolve_run
from orchestration.scenarios import build_system, load_scenario
from orchestration.engine.system import load_system, system_toml

pytestmark = pytest.mark.fmu

STAMP = "resources/ssmr_source_version.txt"


def kinematic_system_file(folder: Path, fmu_dir: Path, stop_time: float = 0.2) -> Path:
    """paper-regulation-1 at the kinematic level, written as a plain system file."""
    resolved = resolve_run("paper-regulation-1", RunOptions(level="kinematic", stop_time=stop_time, fmu_dir=fmu_dir))
    path = folder / "kinematic-system.toml"
    path.write_text(system_toml(resolved.system))
    return path


@pytest.fixture()
def system_file(tmp_path, ssmr_fmu_dir) -> Path:
    return kinematic_system_file(tmp_path, ssmr_fmu_dir)


def test_system_toml_round_trips(system_file):
    system = load_system(system_file)
    assert load_system(system_file) == system
    assert is_system_file(system_file) and not is_system_file("paper-regulation-1")
    assert [i.name for i in system.instances] == ["reference", "kinematic", "plant"]


def test_scenario_resolves_as_build_system_does(ssmr_fmu_dir):
    options = RunOptions(level="kinematic", sets=(("kinematic", "k1", 0.7),), rates={"plant": 2000.0},
                         stop_time=1.0, output_interval=0.02, scheme="jacobi", fmu_dir=ssmr_fmu_dir)
    resolved = resolve_run("paper-tracking-2", options)
    sc = load_scenario("paper-tracking-2")
    system, info = build_system(sc, level="kinematic", sets=[("kinematic", "k1", 0.7)], rates={"plant": 2000.0},
                                stop_time=1.0, output_interval=0.02, scheme="jacobi", fmu_dir=ssmr_fmu_dir)
    assert resolved.system == system and resolved.info == info
    assert (resolved.name, resolved.level, resolved.scenario) == ("paper-tracking-2", "kinematic", sc)
    assert dict(resolved.paper) == dict(sc.paper) and "settling_time" in resolved.paper


# ------------------------------------------------------------------ each override on a system file


def test_set_applies_to_a_system_file(system_file):
    resolved = resolve_run(system_file, RunOptions(sets=(("kinematic", "k1", 0.7),)))
    assert resolved.system.instance("kinematic").parameters["k1"] == 0.7
    assert resolved.info["parameters"]["kinematic"]["k1"] == 0.7
    assert resolve_run(system_file).system.instance("kinematic").parameters["k1"] == 0.5


def test_set_of_an_unknown_instance_is_refused(system_file):
    with pytest.raises(ConfigError, match=r"--set ghost\.k1=1: no instance 'ghost' in .*instances: reference, "
                                          r"kinematic, plant"):
        resolve_run(system_file, RunOptions(sets=(("ghost", "k1", 1),)))


def test_set_of_an_unknown_parameter_is_refused_with_the_fmus_parameters(system_file):
    with pytest.raises(ConfigError, match=r"--set kinematic\.k9=1: the FMU of instance 'kinematic' "
                                          r"\(KinematicController\.fmu\) has no variable 'k9'; variables it can be given: .*k1"):
        resolve_run(system_file, RunOptions(sets=(("kinematic", "k9", 1),)))


def test_rate_applies_to_a_system_file(system_file):
    resolved = resolve_run(system_file, RunOptions(rates={"plant": 2000.0}))
    assert resolved.system.instance("plant").step == 1 / 2000
    assert resolved.system.instance("kinematic").step == 1e-3
    assert resolved.info["rates_hz"] == {"reference": 1000.0, "kinematic": 1000.0, "plant": 2000.0}


def test_rate_of_an_unknown_instance_is_refused(system_file):
    with pytest.raises(ConfigError, match=r"--rate ghost=100: no instance 'ghost'"):
        resolve_run(system_file, RunOptions(rates={"ghost": 100.0}))


def test_a_rate_without_a_common_tick_is_refused_naming_the_flags(system_file):
    with pytest.raises(ConfigError, match=r"with --rate plant=3141.59: .*step of instance 'plant' .*no common tick"):
        resolve_run(system_file, RunOptions(rates={"plant": 3141.5926535}))


def test_a_commensurate_rate_ticks_at_the_common_divisor(system_file):
    grid = resolve_run(system_file, RunOptions(rates={"plant": 700.0})).system.time_grid()
    assert grid.base_step == 1 / 7000 and grid.instance_ticks == (7, 7, 10)


def test_stop_time_applies_to_a_system_file(system_file):
    assert resolve_run(system_file, RunOptions(stop_time=0.1)).system.stop_time == 0.1


def test_output_interval_applies_to_a_system_file(system_file):
    system = resolve_run(system_file, RunOptions(output_interval=0.05)).system
    assert system.output_interval == 0.05 and system.time_grid().n_rows == 5


def test_scheme_applies_to_a_system_file(system_file):
    assert resolve_run(system_file).system.scheme == "gauss_seidel"
    assert resolve_run(system_file, RunOptions(scheme="jacobi")).system.scheme == "jacobi"


def test_level_is_refused_for_a_system_file(system_file):
    with pytest.raises(ConfigError, match=r"--level motor: a system file has no levels"):
        resolve_run(system_file, RunOptions(level="motor"))


def test_fmu_dir_is_refused_for_a_system_file(system_file, ssmr_fmu_dir):
    with pytest.raises(ConfigError, match=r"--fmu-dir .*: a system file names its FMUs itself"):
        resolve_run(system_file, RunOptions(fmu_dir=ssmr_fmu_dir))


def test_system_file_info(system_file):
    resolved = resolve_run(system_file)
    assert (resolved.name, resolved.level, resolved.scenario, dict(resolved.paper)) == (
        "kinematic-system", SYSTEM_LEVEL, None, {})
    assert resolved.info["system_file"] == str(system_file)
    assert resolved.info["models"] == {"reference": "Reference", "kinematic": "KinematicController",
                                       "plant": "KinematicPlant"}


@pytest.mark.parametrize("kwargs,match", [
    ({"stop_time": -1.0}, r"--stop-time must be > 0, got -1\.0, e\.g\. --stop-time 2"),
    ({"output_interval": 0.0}, r"--output-interval must be > 0, got 0\.0"),
    ({"rates": {"plant": 0.0}}, r"--rate plant=0\.0: expected a rate in Hz > 0"),
    ({"level": "quantum"}, r"--level 'quantum': unknown level; valid levels: kinematic, dynamic, motor"),
    ({"scheme": "euler"}, r"scheme 'euler': valid schemes: gauss_seidel, jacobi"),
])
def test_bad_options_are_refused_by_name(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        RunOptions(**kwargs)


def test_run_options_are_frozen():
    options = RunOptions(rates={"plant": 1000.0})
    with pytest.raises(AttributeError):
        options.stop_time = 1.0
    with pytest.raises(TypeError):
        options.rates["plant"] = 5.0


# ------------------------------------------------------------------ source stamps of a system file


def restamp(src: Path, dest: Path, stamp: str | None) -> Path:
    """Copy the FMU `src` to `dest` with its source stamp replaced by `stamp` (None: removed)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if item.filename == STAMP:
                if stamp is not None:
                    zout.writestr(item, stamp + "\n")
            else:
                zout.writestr(item, zin.read(item.filename))
    return dest


def two_references(tmp_path: Path, fmu_a: Path, fmu_b: Path) -> Path:
    path = tmp_path / "two.toml"
    path.write_text(f'stop_time = 0.1\n[instances.ref_a]\nfmu = "{fmu_a}"\nrate = 100.0\n'
                    f'[instances.ref_b]\nfmu = "{fmu_b}"\nrate = 100.0\n')
    return path


def test_mixed_source_stamps_are_refused_for_a_system_file(tmp_path, ssmr_fmu_dir):
    a = shutil.copy(ssmr_fmu_dir / "Reference.fmu", tmp_path / "RefA.fmu")
    b = restamp(ssmr_fmu_dir / "Reference.fmu", tmp_path / "RefB.fmu", "0.0.0+other")
    with zipfile.ZipFile(a) as z:
        stamp_a = z.read(STAMP).decode().strip()
    with pytest.raises(ConfigError, match=r"refusing a mix of FMUs built from different sources") as info:
        resolve_run(two_references(tmp_path, a, b))
    message = str(info.value)
    assert f"ref_a (RefA.fmu) built from {stamp_a}" in message and "ref_b (RefB.fmu) built from 0.0.0+other" in message


def test_a_foreign_fmu_without_a_stamp_is_not_checked(tmp_path, ssmr_fmu_dir):
    a = shutil.copy(ssmr_fmu_dir / "Reference.fmu", tmp_path / "RefA.fmu")
    b = restamp(ssmr_fmu_dir / "Reference.fmu", tmp_path / "Foreign.fmu", None)
    resolved = resolve_run(two_references(tmp_path, a, b))
    assert [i.name for i in resolved.system.instances] == ["ref_a", "ref_b"]
