"""SSP 1.0 export (orchestration.export.ssp): schema validity, content against the System, fmpy's SSP reader."""

from __future__ import annotations

import hashlib
import math
import zipfile
from pathlib import Path

import fmpy
import pytest
from lxml import etree

from orchestration.cli import main
from orchestration.engine.errors import EXIT_OK, EXIT_USAGE, ConfigError
from orchestration.scenarios import build_system, load_scenario
from orchestration.export.ssp import (
    PARAMETER_SET_NAME,
    OSP_NS,
    SSC_NS,
    SSD_NS,
    SSMR_NS,
    SSV_NS,
    export_ssp,
)
from orchestration.engine.system import Instance, System

pytestmark = pytest.mark.fmu

SCHEMA_DIR = Path(fmpy.__file__).parent / "ssp" / "schema"
"""fmpy ships the SSP 1.0 schemas (identical to libcosim's tests/data/ssp/SSP10 copies)."""
OSP_SCHEMA = Path(__file__).parent / "data" / "ssp_schema" / "OSPAnnotations.xsd"
LEVELS = ("kinematic", "dynamic", "motor")
NS = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS, "ssmr": SSMR_NS}


def _schema(path: Path) -> etree.XMLSchema:
    return etree.XMLSchema(etree.parse(str(path)))


def _osp_schema() -> etree.XMLSchema:
    """libcosim's OSPAnnotations.xsd, with its ``osp:Algorithm`` choice made deterministic.

    The stored file is verbatim; its ``<xs:choice>`` of ``osp:FixedStepAlgorithm`` and ``<xs:any>`` (any
    namespace) breaks XSD 1.0's Unique Particle Attribution rule, so libxml2 refuses to compile it. Restricting
    the wildcard to other namespaces keeps every document it was meant to accept.
    """
    text = OSP_SCHEMA.read_text()
    wildcard = '<xs:any processContents="skip"/>'
    assert wildcard in text
    deterministic = text.replace(wildcard, '<xs:any namespace="##other" processContents="skip"/>')
    return etree.XMLSchema(etree.fromstring(deterministic.encode()))


def _assert_valid(schema: etree.XMLSchema, element: etree._Element, what: str) -> None:
    doc = etree.ElementTree(etree.fromstring(etree.tostring(element)))  # a standalone copy
    assert schema.validate(doc), f"{what}: " + "; ".join(str(e) for e in schema.error_log)


@pytest.fixture(scope="module")
def exported(ssmr_fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[System, Path]]:
    """paper-regulation-1 at each level: the resolved System and its exported .ssp."""
    out = tmp_path_factory.mktemp("ssp")
    scenario = load_scenario("paper-regulation-1")
    result = {}
    for level in LEVELS:
        system, info = build_system(scenario, level=level, stop_time=2.0, fmu_dir=ssmr_fmu_dir)
        result[level] = (system, export_ssp(system, out / f"paper-regulation-1-{level}.ssp", info))
    return result


def _ssd(ssp: Path) -> etree._Element:
    with zipfile.ZipFile(ssp) as zf:
        return etree.fromstring(zf.read("SystemStructure.ssd"))


@pytest.mark.parametrize("level", LEVELS)
def test_ssd_is_valid_ssp_1_0(exported: dict, level: str) -> None:
    _, ssp = exported[level]
    root = _ssd(ssp)
    assert SCHEMA_DIR.joinpath("SystemStructureDescription.xsd").is_file(), "fmpy no longer ships the SSP schemas"
    _assert_valid(_schema(SCHEMA_DIR / "SystemStructureDescription.xsd"), root, "SystemStructure.ssd")
    # the SSD schema checks the inline parameter sets and the annotations laxly: validate them on their own
    ssv = _schema(SCHEMA_DIR / "SystemStructureParameterValues.xsd")
    sets = root.findall(".//ssd:ParameterValues/ssv:ParameterSet", NS)
    assert sets
    for pset in sets:
        _assert_valid(ssv, pset, f"parameter set {pset.get('name')}")
    osp = _osp_schema()
    hints = root.findall(".//osp:StepSizeHint", NS)
    algorithms = root.findall(".//osp:Algorithm", NS)
    assert len(algorithms) == 1
    for element in hints + algorithms:
        _assert_valid(osp, element, etree.QName(element).localname)


@pytest.mark.parametrize("level", LEVELS)
def test_every_parameter_set_has_the_one_name(exported: dict, level: str) -> None:
    """One name for every component's set: Ecos applies only the sets of the name given at initialization
    (tests/test_ecos.py), libcosim applies every binding (tests/test_libcosim.py). Integer stays Integer."""
    system, ssp = exported[level]
    root = _ssd(ssp)
    for comp, inst in zip(root.findall("ssd:System/ssd:Elements/ssd:Component", NS), system.instances):
        sets = comp.findall("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet", NS)
        assert [s.get("name") for s in sets] == ([PARAMETER_SET_NAME] if inst.parameters else [])
    assert root.find("ssd:System/ssd:ParameterBindings", NS) is None   # Ecos reads none at system level
    kind = root.find("ssd:System/ssd:Elements/ssd:Component[@name='reference']//ssv:Parameter[@name='kind']", NS)
    assert etree.QName(kind[0]).localname == "Integer"


@pytest.mark.parametrize("level", LEVELS)
def test_ssd_describes_the_system(exported: dict, level: str) -> None:
    system, ssp = exported[level]
    root = _ssd(ssp)
    components = root.findall("ssd:System/ssd:Elements/ssd:Component", NS)
    assert [c.get("name") for c in components] == [i.name for i in system.instances]
    units = {u.get("name"): u.find("ssc:BaseUnit", NS) for u in root.findall("ssd:Units/ssc:Unit", NS)}
    with zipfile.ZipFile(ssp) as zf:
        for comp, inst in zip(components, system.instances):
            assert comp.get("type") == "application/x-fmu-sharedlibrary"
            source = comp.get("source")
            assert source == f"resources/{inst.fmu.name}"
            assert hashlib.sha256(zf.read(source)).digest() == hashlib.sha256(inst.fmu.read_bytes()).digest()
            md = fmpy.read_model_description(str(inst.fmu))
            variables = {v.name: v for v in md.modelVariables}
            connectors = {c.get("name"): c for c in comp.findall("ssd:Connectors/ssd:Connector", NS)}
            ports = [v.name for v in md.modelVariables if v.causality in ("input", "output")]
            assert list(connectors)[: len(ports)] == ports
            assert set(connectors) == set(ports) | {p for p in inst.parameters if variables[p].causality == "parameter"}
            for name, conn in connectors.items():
                var = variables[name]
                assert conn.get("kind") == var.causality
                typed = conn[0]
                assert etree.QName(typed).localname == var.type
                if var.type == "Real":
                    assert typed.get("unit") == var.unit
                    base = {k: int(typed_v) for k, typed_v in units[var.unit].attrib.items()}
                    definition = next(u for u in md.unitDefinitions if u.name == var.unit).baseUnit
                    expected = {k: getattr(definition, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
                                if definition is not None and getattr(definition, k)}
                    assert base == expected, var.unit
            parameters = comp.findall(".//ssv:Parameter", NS)
            assert len(parameters) == len(inst.parameters)
            for p in parameters:
                value = p[0]
                expected = inst.parameters[p.get("name")]
                assert etree.QName(value).localname == variables[p.get("name")].type
                text = value.get("value")
                parsed = float(text) if variables[p.get("name")].type == "Real" else int(text)
                assert parsed == expected
            hint = comp.find("ssd:Annotations/ssc:Annotation[@type='com.opensimulationplatform']/osp:StepSizeHint", NS)
            assert float(hint.get("value")) == inst.step
    connections = root.findall("ssd:System/ssd:Connections/ssd:Connection", NS)
    assert [(c.get("startElement") + "." + c.get("startConnector"), c.get("endElement") + "." + c.get("endConnector"))
            for c in connections] == [(c.source, c.target) for c in system.connections]
    experiment = root.find("ssd:DefaultExperiment", NS)
    assert float(experiment.get("startTime")) == system.start_time
    assert float(experiment.get("stopTime")) == system.stop_time
    base = experiment.find(".//osp:FixedStepAlgorithm", NS)
    assert float(base.get("baseStepSize")) == system.resolved_base_step
    own = root.find("ssd:Annotations/ssc:Annotation[@type='org.ssmr-cosim']/ssmr:Experiment", NS)
    assert own.get("scheme") == system.scheme and own.get("level") == level


@pytest.mark.parametrize("level", LEVELS)
def test_fmpy_reads_the_ssd(exported: dict, level: str) -> None:
    from fmpy.ssp.ssd import read_ssd

    system, ssp = exported[level]
    ssd = read_ssd(str(ssp), validate=True)  # fmpy validates against the same SSP 1.0 schema
    assert [e.name for e in ssd.system.elements] == [i.name for i in system.instances]
    assert len(ssd.system.connections) == len(system.connections)
    for element, inst in zip(ssd.system.elements, system.instances):
        values = {p.name: p.value for b in element.parameterBindings for s in b.parameterValues for p in s.parameters}
        assert set(values) == set(inst.parameters)
        for name, text in values.items():
            assert math.isclose(float(text), float(inst.parameters[name]), rel_tol=0, abs_tol=0)


def test_fmpy_simulate_fmu_refuses_an_ssp(exported: dict) -> None:
    """fmpy.simulate_fmu treats the .ssp as an FMU and finds no binaries in it (docs/export.md)."""
    _, ssp = exported["kinematic"]
    with pytest.raises(Exception, match="cannot be simulated on the current platform"):
        fmpy.simulate_fmu(str(ssp), stop_time=0.01)


def test_export_rejects_a_bad_parameter_and_keeps_the_old_file(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "s.ssp"
    good = System(instances=(Instance("reference", ssmr_fmu_dir / "Reference.fmu", 1e-3, {"kind": 2}),))
    export_ssp(good, out)
    before = out.read_bytes()
    bad = System(instances=(Instance("reference", ssmr_fmu_dir / "Reference.fmu", 1e-3, {"kind": 0.5}),))
    with pytest.raises(ConfigError, match="parameter reference.kind is of type Integer"):
        export_ssp(bad, out)
    unknown = System(instances=(Instance("reference", ssmr_fmu_dir / "Reference.fmu", 1e-3, {"nope": 1.0}),))
    with pytest.raises(ConfigError, match="unknown parameter reference.nope"):
        export_ssp(unknown, out)
    with pytest.raises(ConfigError, match="worker_threads must be an integer >= 0"):
        export_ssp(good, out, worker_threads=-1)
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.ssp"]


def test_export_command(ssmr_fmu_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "pt2.ssp"
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "export-ssp", "paper-tracking-2", str(out), "--level", "kinematic",
                 "--set", "kinematic.k1=0.7", "--rate", "plant=2000", "--stop-time", "3", "--no-build",
                 "--worker-threads", "0"]) == EXIT_OK
    assert str(out) in capsys.readouterr().out
    root = _ssd(out)
    kinematic = root.find("ssd:System/ssd:Elements/ssd:Component[@name='kinematic']", NS)
    assert kinematic.find(".//ssv:Parameter[@name='k1']/ssv:Real", NS).get("value") == "0.7"
    plant = root.find("ssd:System/ssd:Elements/ssd:Component[@name='plant']", NS)
    assert float(plant.find(".//osp:StepSizeHint", NS).get("value")) == 1 / 2000
    assert root.find("ssd:DefaultExperiment", NS).get("stopTime") == "3.0"
    algorithm = root.find(".//osp:FixedStepAlgorithm", NS)
    assert float(algorithm.get("baseStepSize")) == 1 / 2000 and algorithm.get("numWorkerThreads") == "0"
    _assert_valid(_osp_schema(), algorithm.getparent(), "osp:Algorithm")
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "export-ssp", "paper-tracking-2", str(tmp_path / "x.ssp"),
                 "--set", "motor.k4", "--no-build"]) == EXIT_USAGE
    assert "expected instance.parameter=value" in capsys.readouterr().err
    assert not (tmp_path / "x.ssp").exists()
