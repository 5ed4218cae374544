"""Build every SSMR FMU from the current sources into one folder, in one go.

Each FMU bundles the shared packages `modelmath` (the math) and `fmukit` (wrapper support)
under those single names, built from one source version for all FMUs. The build then patches
each modelDescription.xml from the model's interface data, modelmath.interfaces.INTERFACES
(the variables the wrapper registers; pythonfmu 0.7 writes none of this): `unit` attributes and <UnitDefinitions>, `initial` of outputs, explicit variability of
Integer variables, <Outputs> with their real `dependencies`, <InitialUnknowns>, and the
`version` attribute = the source version stamp (also written to resources/ssmr_source_version.txt),
so a mix of FMUs built from different sources can be detected and refused.

Where the sources are: the wrapper scripts and this file in `COMPONENTS` (this file's folder:
``components/`` of a source checkout, ``ssmr_components/`` of an installed wheel); `modelmath`
and `fmukit` in that folder or beside it (an installed wheel has ``modelmath`` top-level in
site-packages and ``fmukit`` in ``ssmr_components/``). The stamp hashes paths
relative to those folders, so a checkout and a wheel of the same sources carry the same stamp.
"""
from __future__ import annotations

import hashlib
import importlib
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

__all__ = ["COMPONENTS", "FMU_SCRIPTS", "package_dir", "source_files", "source_version", "build_all",
           "project_version"]

COMPONENTS = Path(__file__).resolve().parent
FMU_SCRIPTS = {
    "Plant": "ssmr_plant.py",
    "KinematicPlant": "ssmr_kinematic_plant.py",
    "Drive": "ssmr_drive.py",
    "Reference": "ssmr_reference.py",
    "KinematicController": "ssmr_kinematic_controller.py",
    "DynamicController": "ssmr_dynamic_controller.py",
    "MotorController": "ssmr_motor_controller.py",
}
_PACKAGES = ("modelmath", "fmukit")
_LOADER_FILES = ("fmuloader.py", "loader/fmi2_loader.c")  # the binary loader in front of pythonfmu's
_UNIT_BASE = {  # SI base-unit exponents of each unit used (FMI 2.0 <BaseUnit>)
    "m": dict(m=1), "m/s": dict(m=1, s=-1), "m/s2": dict(m=1, s=-2), "rad": dict(rad=1),
    "rad/s": dict(rad=1, s=-1), "rad/s2": dict(rad=1, s=-2), "s": dict(s=1), "1/s": dict(s=-1),
    "s/m": dict(s=1, m=-1), "kg": dict(kg=1), "kg.m2": dict(kg=1, m=2),
    "N.m": dict(kg=1, m=2, s=-2), "V": dict(kg=1, m=2, s=-3, A=-1), "A": dict(A=1),
    "H": dict(kg=1, m=2, s=-2, A=-2), "Ohm": dict(kg=1, m=2, s=-3, A=-2),
    "V.s/rad": dict(kg=1, m=2, s=-2, A=-1, rad=-1), "N.m/A": dict(kg=1, m=2, s=-2, A=-1),
    "1": {}, "N.m/s": dict(kg=1, m=2, s=-3),
}


def project_version() -> str:
    """The package version: from pyproject.toml in a source checkout, else from the installed metadata."""
    pyproject = COMPONENTS.parent / "pyproject.toml"
    if pyproject.is_file():
        import tomllib
        return tomllib.loads(pyproject.read_text())["project"]["version"]
    from importlib.metadata import version
    return version("ssmr-cosim")


def package_dir(name: str) -> Path:
    """Folder of the shared package `name` ("modelmath" or "fmukit") that the FMUs bundle.

    The copy beside this file (a source checkout; `fmukit` of an installed wheel), else the one
    beside this file's folder (`modelmath` of an installed wheel, top-level in site-packages).
    Found by place, not by import: once FMUs ran in a process, `import modelmath` there resolves
    to a copy inside an FMU's (temporary) resources/, and so does a search of sys.path.

    Raises
    ------
    RuntimeError
        If `name` is in neither place.
    """
    for folder in (COMPONENTS / name, COMPONENTS.parent / name):
        if (folder / "__init__.py").is_file():
            return folder
    raise RuntimeError(f"the package {name!r} that the FMUs bundle is neither in {COMPONENTS} nor beside it in "
                       f"{COMPONENTS.parent}; reinstall the project (pip install .) or build from its checkout")


def source_files() -> list[tuple[str, Path]]:
    """Every file the FMUs are built from, as (relative name, path), in stamp order.

    Relative names: ``ssmr_*.py`` and ``build.py`` relative to `COMPONENTS`, ``<package>/<path>``
    for the modules of `modelmath` and `fmukit` - the same in a checkout and in an installed wheel.
    """
    files = [(s, COMPONENTS / s) for s in sorted(FMU_SCRIPTS.values())]
    files += [(name, COMPONENTS / name) for name in ("build.py", "native.py")]
    files += [(name, COMPONENTS / name) for name in _LOADER_FILES]
    for pkg in _PACKAGES:
        root = package_dir(pkg)
        files += [(f"{pkg}/{f.relative_to(root).as_posix()}", f) for f in sorted(root.rglob("*.py"))]
    return files


def source_version() -> str:
    """Version stamp of the FMU sources: project version + SHA-256 (12 hex) of every source file.

    Hashes each file's relative name (`source_files`) and bytes, so the stamp of a source checkout
    and of an installed wheel of the same sources is the same.
    """
    digest = hashlib.sha256()
    for name, path in source_files():
        digest.update(name.encode())
        digest.update(path.read_bytes())
    return f"{project_version()}+{digest.hexdigest()[:12]}"


def _stamp_name() -> str:
    sys.path.insert(0, str(COMPONENTS))
    try:
        from fmukit import SOURCE_VERSION_FILE
    finally:
        sys.path.remove(str(COMPONENTS))
    return SOURCE_VERSION_FILE


def _model_class(model: str):
    sys.path.insert(0, str(COMPONENTS))
    try:
        module = importlib.import_module(Path(FMU_SCRIPTS[model]).stem)
        return getattr(module, model)
    finally:
        sys.path.remove(str(COMPONENTS))


def _interface(model: str):
    """The interface data of one model (modelmath.interfaces), imported from these sources."""
    sys.path.insert(0, str(COMPONENTS))
    try:
        return importlib.import_module("modelmath.interfaces").INTERFACES[model]
    finally:
        sys.path.remove(str(COMPONENTS))


def _patch_description(xml: bytes, cls, version: str) -> bytes:
    root = ET.fromstring(xml)
    root.set("version", version)
    variables = _interface(cls.__name__).variables
    spec = {v.name: v for v in variables}
    units = sorted({v.unit for v in variables})
    unknown = [u for u in units if u not in _UNIT_BASE]
    if unknown:
        raise ValueError(f"{cls.__name__}: units {unknown} have no base-unit definition in build.py")
    model_vars = root.find("ModelVariables")
    index = {}
    for i, sv in enumerate(model_vars.findall("ScalarVariable"), start=1):
        name = sv.get("name")
        index[name] = i
        v = spec[name]
        typed = sv[0]
        if v.kind == "Real":
            typed.set("unit", v.unit)
        if v.min is not None:
            typed.set("min", repr(v.min))
        if v.max is not None:
            typed.set("max", repr(v.max))
        if v.causality == "output":
            sv.set("initial", "calculated")
            typed.attrib.pop("start", None)
        if v.kind == "Integer":
            sv.set("variability", "fixed" if v.causality == "parameter" else "discrete")
    # FMI 2.0 element order: CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, ...
    unit_defs = ET.Element("UnitDefinitions")
    for u in units:
        unit = ET.SubElement(unit_defs, "Unit", name=u)
        base = _UNIT_BASE[u]
        if base:
            ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in base.items()})
    old = root.find("UnitDefinitions")
    if old is not None:
        root.remove(old)
    root.insert(list(root).index(root.find("CoSimulation")) + 1, unit_defs)
    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [v for v in variables if v.causality == "output"]
    if outputs:
        out_node = ET.SubElement(structure, "Outputs")
        for v in outputs:
            deps = " ".join(str(index[d]) for d in v.depends)
            kinds = " ".join("dependent" for _ in v.depends)
            attrs = {"index": str(index[v.name]), "dependencies": deps}
            if v.depends:
                attrs["dependenciesKind"] = kinds
            ET.SubElement(out_node, "Unknown", attrs)
        init_node = ET.SubElement(structure, "InitialUnknowns")
        for v in outputs:
            ET.SubElement(init_node, "Unknown", {"index": str(index[v.name])})
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build_all(dest: Path | str | None = None, models: list[str] | None = None,
              compiled_cache: Path | str | None = None) -> list[Path]:
    """Build the FMUs (all seven by default) into `dest` (default: <project>/fmus of a source checkout).

    Returns the paths of the FMUs written. Existing FMUs of the same names are replaced
    atomically (written to a temporary file, then renamed). The model math is compiled into, or
    reused from, the folder `compiled_cache` (components/native.py; `ssmr-cosim build` passes the
    user cache's); without one it is compiled for this build only, in a temporary folder.

    Raises
    ------
    ValueError
        If `dest` is None outside a source checkout (an installed copy has no project folder;
        `orchestration.fmus.build_fmus` passes its default FMU folder).
    """
    from pythonfmu import FmuBuilder
    from fmuloader import install_loader  # components/ is on sys.path: build.py runs as a script
    from native import ensure_compiled, compiled_files

    if not FmuBuilder.has_binary():
        import pythonfmu
        raise RuntimeError(f"pythonfmu imported from {pythonfmu.__file__} has no binaries (a copy bundled in "
                           "an FMU's resources?); build in a fresh interpreter: python components/build.py DEST")
    if dest is None:
        if not (COMPONENTS.parent / "pyproject.toml").is_file():
            raise ValueError(f"no destination folder given and {COMPONENTS} is not in a source checkout; "
                             "give one: python build.py DEST (or use `ssmr-cosim build`)")
        dest = COMPONENTS.parent / "fmus"
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    version = source_version()
    stamp = _stamp_name()
    written = []
    with tempfile.TemporaryDirectory(prefix="ssmr_build_") as tmp:
        tmp = Path(tmp)
        compiled, why = ensure_compiled(package_dir("modelmath"), compiled_cache or tmp / "compiled")
        if compiled is None:
            print(f"note: the FMUs ship pure-Python model math ({why})", file=sys.stderr)
        extensions = compiled_files(compiled) if compiled is not None else []
        for model in models or list(FMU_SCRIPTS):
            script = COMPONENTS / FMU_SCRIPTS[model]
            cls = _model_class(model)
            raw = Path(FmuBuilder.build_FMU(script, dest=tmp / f"{model}.raw.fmu",
                                            project_files=[package_dir(p) for p in _PACKAGES]))
            final_tmp = dest / f".{model}.fmu.tmp"
            with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(final_tmp, "w", zipfile.ZIP_DEFLATED) as zout:
                for item in zin.infolist():
                    if "__pycache__" in item.filename:
                        continue
                    data = zin.read(item.filename)
                    if item.filename == "modelDescription.xml":
                        data = _patch_description(data, cls, version)
                    zout.writestr(item, data)
                zout.writestr(f"resources/{stamp}", version + "\n")
                for name, path in extensions:   # beside the .py files: the import system prefers them
                    zout.write(path, f"resources/{name}")
            install_loader(final_tmp)  # Linux: loads libpython itself in hosts that are not Python
            with zipfile.ZipFile(final_tmp) as z:
                if not any(n.startswith("binaries/") for n in z.namelist()):
                    raise RuntimeError(f"{model}: the built FMU has no binaries/")
            target = dest / f"{model}.fmu"
            final_tmp.replace(target)
            written.append(target)
    return written


def main(argv: list[str] | None = None) -> int:
    """``python build.py [DEST] [MODEL ...] [--compiled-cache DIR]``: build, print each FMU's path."""
    import argparse
    parser = argparse.ArgumentParser(prog="python build.py", description="Build the SSMR FMUs from these sources.")
    parser.add_argument("dest", nargs="?", default=None, help="the folder of the FMUs (default: <checkout>/fmus)")
    parser.add_argument("models", nargs="*", help=f"models to build (default all: {', '.join(FMU_SCRIPTS)})")
    parser.add_argument("--compiled-cache", type=Path, default=None,
                        help="folder of the compiled model math, reused by later builds (default: compiled for "
                             "this build only)")
    args = parser.parse_args(argv)
    for path in build_all(args.dest, args.models or None, args.compiled_cache):
        print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover - run by orchestration.fmus.build_fmus, or by hand
    sys.exit(main())
