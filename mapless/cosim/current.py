"""The tidal-current source: an FMI 2.0 co-simulation FMU whose model (a mean flow plus one
tidal-current ellipse, docs/cosim.md Eq. (C1)-(C3)) is plain C in plant/envsrc, built by the
package's CMake build beside the AUV core (linux64) and, on request, cross-built for win64 with
mingw-w64. The model description is generated from the C variable table, as the AUV's is.

    build_current_fmu("TidalCurrent.fmu")   # parameters: the system structure's initial values
"""
from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import os
import shutil
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable
from xml.sax.saxutils import quoteattr

import mapless.plant
from mapless import __version__
from mapless.errors import UserError

MODEL_IDENTIFIER = "mapless_tidal_current"
MODEL_NAME = "mapless tidal current (mean flow + one tidal ellipse)"
FMU_NAME = "TidalCurrent.fmu"
# beside the plant package: plant/envsrc in a checkout, mapless/plant/envsrc in the wheel
ENVSRC = Path(mapless.plant.__file__).resolve().parent / "envsrc"
# in the order CMakeLists.txt hashes them into the GUID (TIDE_FILES), and the ones compiled
TIDE_FILES = ("tidal_current.c", "tidal_current.h", "tidal_fmi2.c")
TIDE_SOURCES = ("tidal_current.c", "tidal_fmi2.c")
PLATFORMS = ("linux64", "win64")


class _CVariable(ctypes.Structure):
    _fields_ = [
        ("vr", ctypes.c_uint),
        ("name", ctypes.c_char_p),
        ("causality", ctypes.c_char_p),
        ("description", ctypes.c_char_p),
        ("unit", ctypes.c_char_p),
        ("start", ctypes.c_double),
    ]


@dataclass(frozen=True)
class Variable:
    """One row of the tidal model's variable table (plant/envsrc/tidal_current.h); all Real."""

    vr: int
    name: str
    causality: str  # "parameter" or "output"
    description: str
    unit: str
    start: float


def library_path() -> str:
    """Path of the compiled tidal-current library (the FMU's binary)."""
    spec = importlib.util.find_spec("mapless.plant._tidalcurrent")
    if spec is None or not spec.origin or not os.path.exists(spec.origin):
        raise UserError("the compiled tidal-current source (mapless.plant._tidalcurrent) is missing: "
                        "reinstall the package with `pip install -e .` (or `make install`), which builds it")
    return spec.origin


@lru_cache(maxsize=1)
def _lib() -> ctypes.CDLL:
    so = ctypes.CDLL(library_path())
    so.tide_variable_count.restype, so.tide_variable_count.argtypes = ctypes.c_int, []
    so.tide_variable_at.restype, so.tide_variable_at.argtypes = ctypes.POINTER(_CVariable), [ctypes.c_int]
    so.tide_guid.restype, so.tide_guid.argtypes = ctypes.c_char_p, []
    return so


def guid() -> str:
    return _lib().tide_guid().decode()


@lru_cache(maxsize=1)
def variables() -> tuple[Variable, ...]:
    """The variable table in its order (the order of the model description)."""
    so = _lib()
    rows = []
    for k in range(so.tide_variable_count()):
        c = so.tide_variable_at(k).contents
        rows.append(Variable(vr=c.vr, name=c.name.decode(), causality=c.causality.decode(),
                             description=c.description.decode(), unit=c.unit.decode(), start=c.start))
    return tuple(rows)


def parameter_names() -> tuple[str, ...]:
    return tuple(v.name for v in variables() if v.causality == "parameter")


def model_description() -> str:
    """modelDescription.xml of the tidal-current FMU: the C table's variables and defaults (a system
    structure sets the parameters it wants as initial values)."""
    rows = variables()
    units = sorted({v.unit for v in rows if v.unit})
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f"  modelName={quoteattr(MODEL_NAME)}",
        f'  guid="{guid()}"',
        '  description="Water current at one point: a mean flow plus one tidal-current ellipse (docs/cosim.md, Eq. C1-C3)"',
        f'  generationTool="mapless {__version__}"',
        '  variableNamingConvention="flat"',
        '  numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true"'
        ' canGetAndSetFMUstate="false" canSerializeFMUstate="false" canNotUseMemoryManagementFunctions="true"'
        ' canBeInstantiatedOnlyOncePerProcess="false" providesDirectionalDerivative="false"/>',
        "  <UnitDefinitions>",
        *[f"    <Unit name={quoteattr(u)}/>" for u in units],
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusError" description="errors: bad parameters, bad step sizes"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0" stopTime="60" stepSize="0.5"/>',
        "  <ModelVariables>",
    ]
    outputs = []
    for index, v in enumerate(rows, start=1):
        attrs = [f"name={quoteattr(v.name)}", f'valueReference="{v.vr}"', f"description={quoteattr(v.description)}"]
        real = [f"unit={quoteattr(v.unit)}"] if v.unit else []
        if v.causality == "parameter":
            attrs += ['causality="parameter"', 'variability="fixed"', 'initial="exact"']
            real.append(f'start="{float(v.start)!r}"')
        else:
            attrs += ['causality="output"', 'variability="continuous"']
            outputs.append(index)
        lines += [f"    <ScalarVariable {' '.join(attrs)}>", f"      <Real {' '.join(real)}/>", "    </ScalarVariable>"]
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def sources_guid() -> str:
    """The GUID CMakeLists.txt gives a build of the sources now in plant/envsrc (MD5 of TIDE_FILES)."""
    h = hashlib.md5(b"".join((ENVSRC / f).read_bytes() for f in TIDE_FILES)).hexdigest()
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:]}" + "}"


def build_win64(out: Path) -> Path:
    """Cross-compile plant/envsrc into the win64 DLL with mingw-w64, with the flags and compiler
    the AUV FMU's win64 build uses (mapless.plant.fmu), and the GUID of the linux64 build."""
    import fmpy

    from mapless.plant.fmu import WIN64_CC, WIN64_CFLAGS

    built = guid()
    if not (ENVSRC / TIDE_FILES[0]).exists():
        raise UserError(f"{ENVSRC}: the tidal-current sources are not in this install: win64 needs a source checkout")
    if sources_guid() != built:
        raise UserError(f"{ENVSRC}: the C sources changed since the tidal-current library was built "
                        f"(GUID {sources_guid()} against {built}): rebuild it (make install) first")
    if shutil.which(WIN64_CC) is None:
        raise UserError(f"--platforms win64: the cross compiler {WIN64_CC} is not on PATH "
                        "(Debian/Ubuntu: apt-get install gcc-mingw-w64-x86-64)")
    headers = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    cmd = [WIN64_CC, *WIN64_CFLAGS, f'-DTIDE_GUID="{built}"', "-I", str(ENVSRC), "-I", headers,
           *[str(ENVSRC / f) for f in TIDE_SOURCES], "-o", str(out), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        last = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}"
        raise UserError(f"{WIN64_CC} failed to build the tidal-current win64 binary: {last}")
    return out


def build_current_fmu(out_path: str, platforms: Iterable[str] = ("linux64",)) -> str:
    """Write the tidal-current FMU with the binaries of `platforms` (linux64, win64) and
    docs/cosim.md as its documentation."""
    platforms = tuple(platforms)
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown or not platforms:
        raise UserError(f"tidal-current FMU: platforms {', '.join(unknown) or '(none)'}: it is built for "
                        f"{' and '.join(PLATFORMS)}")
    xml = model_description()
    out_path = os.path.abspath(out_path)
    folder = os.path.dirname(out_path)
    os.makedirs(folder, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=folder, suffix=".fmu.tmp")
    os.close(fd)
    try:
        with tempfile.TemporaryDirectory() as work, zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            if "linux64" in platforms:
                z.write(library_path(), f"binaries/linux64/{MODEL_IDENTIFIER}.so")
            if "win64" in platforms:
                dll = build_win64(Path(work) / f"{MODEL_IDENTIFIER}.dll")
                z.write(dll, f"binaries/win64/{MODEL_IDENTIFIER}.dll")
            doc = ENVSRC.parents[1] / "docs" / "cosim.md"
            if doc.exists():
                z.write(doc, "documentation/cosim.md")
        os.chmod(tmp_name, 0o644)
        shutil.move(tmp_name, out_path)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return out_path
