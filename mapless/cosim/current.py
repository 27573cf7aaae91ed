"""The tidal-current source: an FMI 2.0 co-simulation FMU whose model (a mean flow plus one
tidal-current ellipse, docs/cosim.md Eq. (C1)-(C3)) is plain C in plant/envsrc, built by the
package's CMake build beside the AUV core. The model description is generated from the C
variable table, as the AUV's is.

    build_current_fmu("TidalCurrent.fmu")   # parameters: the system structure's initial values
"""
from __future__ import annotations

import ctypes
import importlib.util
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from xml.sax.saxutils import quoteattr

from mapless import __version__
from mapless.errors import UserError

MODEL_IDENTIFIER = "mapless_tidal_current"
MODEL_NAME = "mapless tidal current (mean flow + one tidal ellipse)"
FMU_NAME = "TidalCurrent.fmu"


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


def build_current_fmu(out_path: str) -> str:
    """Write the tidal-current FMU (its linux64 binary, docs/cosim.md as documentation)."""
    xml = model_description()
    out_path = os.path.abspath(out_path)
    folder = os.path.dirname(out_path)
    os.makedirs(folder, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=folder, suffix=".fmu.tmp")
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.write(library_path(), f"binaries/linux64/{MODEL_IDENTIFIER}.so")
            doc = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "docs", "cosim.md")
            if os.path.exists(doc):
                z.write(doc, "documentation/cosim.md")
        os.chmod(tmp_name, 0o644)
        shutil.move(tmp_name, out_path)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return out_path
