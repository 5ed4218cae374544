"""The SSMR FMUs of this project: where they are, whether they are fresh, and building them.

Every FMU carries the source version stamp of the build (components/build.py). Before a run
the orchestrator checks that every FMU it loads is present and carries the stamp of the
current sources; missing or stale FMUs are rebuilt (all together, so they stay consistent),
or, when building is not allowed, the run is refused with the names of the stale FMUs.

Where the FMUs go (`default_fmu_dir`, overridden by ``--fmu-dir``): ``$SSMR_COSIM_FMU_DIR`` if
set; else ``<project>/fmus`` in a source checkout (an editable install) whose folder is
writable; else the user cache ``$XDG_CACHE_HOME/ssmr-cosim/fmus/<version>`` (XDG_CACHE_HOME
defaults to ~/.cache), as for an installed wheel. The sources the FMUs are built from are
``<project>/components`` in a checkout and the installed ``ssmr_components`` package beside
this one otherwise (docs/install.md).
"""
from __future__ import annotations

import importlib
import logging
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

from . import compiled
from .components import COMPONENTS_DIR, PROJECT_ROOT, SOURCE_CHECKOUT, build_module
from .engine.errors import ConfigError

__all__ = ["FMU_DIR_ENV", "MODELS", "default_fmu_dir", "fmu_stamp", "ensure_fmus", "build_fmus", "share_modelmath",
           "check_same_stamp"]

logger = logging.getLogger(__name__)

FMU_DIR_ENV = "SSMR_COSIM_FMU_DIR"
MODELS = ("Plant", "KinematicPlant", "Drive", "Reference", "KinematicController",
          "DynamicController", "MotorController")
_STAMP = "resources/ssmr_source_version.txt"


def _writable(folder: Path) -> bool:
    """Whether `folder` can be created or written (checked on its nearest existing ancestor)."""
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe.is_dir() and os.access(probe, os.W_OK | os.X_OK)


def default_fmu_dir() -> Path:
    """The folder FMUs are built into and loaded from when no ``--fmu-dir`` is given.

    ``$SSMR_COSIM_FMU_DIR`` if set; else ``<project>/fmus`` in a source checkout where that folder
    is writable; else ``$XDG_CACHE_HOME/ssmr-cosim/fmus/<package version>`` (``~/.cache`` when
    XDG_CACHE_HOME is unset or not absolute, as the XDG base directory spec says). Read at each
    call, so the environment of the moment counts.
    """
    env = os.environ.get(FMU_DIR_ENV)
    if env:
        return Path(env).expanduser()
    if SOURCE_CHECKOUT and _writable(PROJECT_ROOT / "fmus"):
        return PROJECT_ROOT / "fmus"
    cache = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(cache) if os.path.isabs(cache) else Path.home() / ".cache"
    return base / "ssmr-cosim" / "fmus" / _package_version()


def _package_version() -> str:
    module = build_module()
    if module is not None:
        return module.project_version()
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("ssmr-cosim")
    except PackageNotFoundError:
        return "unknown"


def fmu_stamp(fmu: Path) -> str | None:
    """Source version stamped into a built FMU, or None if it has none (or is not a zip)."""
    try:
        with zipfile.ZipFile(fmu) as z:
            return z.read(_STAMP).decode().strip()
    except (KeyError, OSError, zipfile.BadZipFile):
        return None


def build_fmus(fmu_dir: Path | str | None = None) -> list[Path]:
    """Build all seven FMUs from the current sources into `fmu_dir` (default: `default_fmu_dir`).

    The build runs in a fresh interpreter (`python <COMPONENTS_DIR>/build.py DEST`): a process that has
    loaded pythonfmu FMUs imports `pythonfmu` from an FMU's resources/ (which has no binaries), and
    building there would write FMUs without binaries; the builder also imports the FMU scripts.
    The model math is compiled into the user cache (`compiled.cache_folder`), which is bounded after the
    build (`compiled.after_build`). The build's notes (model math shipped as pure Python, and why:
    components/native.py) are logged as warnings.
    """
    import subprocess
    import sys
    if build_module() is None:
        raise ConfigError(f"cannot build FMUs: the sources {COMPONENTS_DIR} are not present "
                          "(reinstall the project: `pip install .` or, from its repository, `pip install -e .`)")
    dest = Path(fmu_dir) if fmu_dir else default_fmu_dir()
    proc = subprocess.run([sys.executable, str(COMPONENTS_DIR / "build.py"), str(dest),
                           "--compiled-cache", str(compiled.cache_folder())], capture_output=True, text=True)
    if proc.returncode != 0:
        raise ConfigError(f"building the FMUs into {dest} failed:\n{proc.stderr[-3000:]}")
    compiled.after_build()
    for line in proc.stderr.splitlines():   # the build's notes (pure-Python model math and why), once
        if line.startswith("note: "):
            logger.warning("%s", line[len("note: "):])
    return [Path(line) for line in proc.stdout.splitlines() if line.strip()]


def ensure_fmus(models, fmu_dir: Path | str | None = None, build: bool = True) -> dict[str, Path]:
    """Return {model: path} for `models`, building when missing or stale (if `build`).

    Also imports `modelmath` into this process (see `share_modelmath`) before any FMU is loaded.

    Raises
    ------
    ConfigError
        If an FMU is missing or stale and `build` is False, if the loaded FMUs were built
        from different source versions, or if a model name is unknown.
    """
    fmu_dir = Path(fmu_dir) if fmu_dir else default_fmu_dir()
    unknown = sorted(set(models) - set(MODELS))
    if unknown:
        raise ConfigError(f"unknown FMU model(s) {', '.join(unknown)}; valid: {', '.join(MODELS)}")
    paths = {m: fmu_dir / f"{m}.fmu" for m in models}
    module = build_module()
    current = module.source_version() if module is not None else None

    def problems() -> list[str]:
        out = []
        for m, p in paths.items():
            stamp = fmu_stamp(p) if p.exists() else None
            if not p.exists():
                out.append(f"{m} (missing)")
            elif stamp is None:
                out.append(f"{m} (no source stamp)")
            elif current is not None and stamp != current:
                out.append(f"{m} (built from {stamp}, sources are {current})")
        return out

    bad = problems()
    if bad and build and module is not None:
        logger.info("building FMUs into %s: %s", fmu_dir, "; ".join(bad))
        build_fmus(fmu_dir)
        bad = problems()
    if bad:
        raise ConfigError(f"FMUs in {fmu_dir} are missing or stale: {'; '.join(bad)}; "
                          "run `ssmr-cosim build`")
    stamps = {m: fmu_stamp(p) for m, p in paths.items()}
    if len(set(stamps.values())) > 1:
        detail = ", ".join(f"{m}={s}" for m, s in stamps.items())
        raise ConfigError(f"refusing a mix of FMUs built from different sources: {detail}; "
                          "run `ssmr-cosim build`")
    share_modelmath()
    return paths


def check_same_stamp(fmus: Mapping[str, Path]) -> dict[str, str]:
    """Refuse project FMUs built from different sources; return {name: stamp} of those with a stamp.

    Parameters
    ----------
    fmus : mapping of str to pathlib.Path
        Instance (or model) name -> FMU file. FMUs without the source stamp (foreign FMUs) are not checked.

    Raises
    ------
    ConfigError
        If the stamped FMUs carry different stamps (the message names every stamped FMU and its stamp).
    """
    stamps = {name: stamp for name, path in fmus.items() if (stamp := fmu_stamp(Path(path))) is not None}
    if len(set(stamps.values())) > 1:
        detail = ", ".join(f"{name} ({Path(fmus[name]).name}) built from {stamp}" for name, stamp in stamps.items())
        raise ConfigError(f"refusing a mix of FMUs built from different sources: {detail}; rebuild them together "
                          "(`ssmr-cosim build`) or use FMUs of one build")
    return stamps


def share_modelmath() -> None:
    """Import `modelmath` from the installed sources (the ones the FMUs were checked against).

    The FMUs run in this interpreter and share `sys.modules`: an FMU's ``import modelmath``
    returns whatever is there. Without this, the first FMU loaded puts its own copy there, from
    its unzip folder, which the master deletes after that run (and `build_system` after its
    Reference probe); FMUs loaded later then fail to import the `modelmath` submodules not yet
    imported (an installed wheel), or import them from whatever else the import system finds
    (an editable install: that checkout's files). Importing it here first makes every FMU in the
    process use one copy whose folder stays. A no-op once `modelmath` is imported (by the program's
    `compiled.use_model_math`, which chose compiled or pure Python); without that choice, the sources.
    """
    try:
        importlib.import_module("modelmath")
    except ImportError:  # not importable: the FMUs keep their bundled copies
        logger.debug("modelmath is not importable; FMUs use the copies in their resources/")
