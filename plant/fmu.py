"""The FMI 2.0 co-simulation FMU: model description generated from the C core's variable
table, packaged with the compiled core (and, on request, a win64 build and its sources), and
driven through fmpy.

    build_fmu("AUV.fmu", scenario)   # the scenario's obstacles and start pose as start values

Every declared start value is also written to resources/start_values.txt, which the binary reads
at fmi2Instantiate (plant/csrc/fmi2_glue.c): the FMU holds its own start values, as FMI 2.0
requires, in any importer. The FMU's GUID is the version-5 UUID of that file in the namespace of
the binary's GUID, so every set of start values has its own.
"""
from __future__ import annotations

import ctypes
import hashlib
import math
import os
import platform
import secrets
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Iterable, Mapping
from xml.sax.saxutils import quoteattr

import numpy as np

from mapless import __version__
from mapless.errors import UserError
from mapless.plant.native import guid, library_path, variables

MODEL_IDENTIFIER = "mapless_auv"
MODEL_NAME = "mapless AUV (3-DOF, 10 sonars)"
DEFAULT_STEP = 0.5  # the policy's control period
START_VALUES_FILE = "start_values.txt"  # in resources/; its name is also in fmi2_glue.c

CSRC = Path(__file__).resolve().parent / "csrc"
# The FMU's C sources, in the order of FMU_SOURCES and MODEL_FILES in CMakeLists.txt: the GUID of
# the binary is the MD5 of these files (sources_guid() checks that they are the ones it was built from).
FMU_SOURCES = ("auv_model.c", "auv_access.c", "auv_sha1.c", "fmi2_glue.c")
FMU_HEADERS = ("auv_model.h", "auv_variables.h", "auv_access.h", "auv_sha1.h")

PLATFORMS = ("linux64", "win64", "source")
WIN64_CC = "x86_64-w64-mingw32-gcc"
# The flags of CMakeLists.txt's build (C99, -O2, no -ffast-math: results must not depend on the
# optimiser's licence to reorder), with only the fmi2* functions exported.
WIN64_CFLAGS = ("-std=gnu99", "-O2", "-Wall", "-Wextra", "-Wno-unused-parameter", "-fvisibility=hidden",
                "-shared", "-static-libgcc")


def _platform_dir() -> str:
    bits = "64" if platform.architecture()[0] == "64bit" else "32"
    system = {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}[platform.system()]
    return f"{system}{bits}"


_SUFFIX = {"linux": ".so", "darwin": ".dylib", "win": ".dll"}


def available_platforms() -> tuple[str, ...]:
    """What this machine can put in an FMU: its own binary, win64 with mingw-w64, the sources."""
    found = [_platform_dir()]
    if "win64" not in found and shutil.which(WIN64_CC):
        found.append("win64")
    return (*found, "source")


def parse_platforms(text: str) -> tuple[str, ...]:
    """`--platforms linux64,win64,source`: each must be known and buildable here."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise UserError(f"--platforms: no platform given (choose from {', '.join(PLATFORMS)})")
    for name in names:
        if name not in PLATFORMS:
            raise UserError(f"--platforms: unknown platform '{name}' (choose from {', '.join(PLATFORMS)})")
        if name == "win64" and name != _platform_dir() and not shutil.which(WIN64_CC):
            raise UserError(f"--platforms win64: the cross compiler {WIN64_CC} is not on PATH "
                            "(Debian/Ubuntu: apt-get install mingw-w64)")
        if name not in ("win64", "source") and name != _platform_dir():
            raise UserError(f"--platforms {name}: this machine builds {_platform_dir()} binaries only")
    return tuple(dict.fromkeys(names))


def _fmt(value, vtype: str) -> str:
    if vtype == "Real":
        return repr(float(value))
    if vtype == "Integer":
        return str(int(value))
    if vtype == "Boolean":
        return "true" if value else "false"
    return str(value)


def _bound(x: float) -> str:
    return repr(float(x))


def declared_start_values(overrides: Mapping[str, object] | None = None) -> dict[str, tuple[object, str]]:
    """Every parameter's and input's start value (name -> (value, FMI type)): the table's default
    unless overridden. Unknown names, outputs and values outside min/max are refused."""
    overrides = dict(overrides or {})
    rows = variables()
    known = {v.name: v for v in rows}
    for name in overrides:
        if name not in known:
            raise UserError(f"FMU start value for unknown variable '{name}'")
        if known[name].causality == "output":
            raise UserError(f"FMU start value for '{name}': outputs have no start value")
    values = {}
    for v in rows:
        if v.causality == "output":
            continue
        value = overrides.get(v.name, "" if v.type == "String" else v.start)
        if v.type == "Real":
            value = float(value)
            if not math.isfinite(value) or not v.min <= value <= v.max:
                raise UserError(f"FMU start value {v.name} = {value!r}: outside its range [{v.min}, {v.max}]")
        elif v.type == "Integer":
            value = int(value)
        elif v.type == "Boolean":
            value = bool(value)
        else:
            value = str(value)
            if any(ch in value for ch in "\r\n\0"):
                raise UserError(f"FMU start value {v.name}: a line break or NUL cannot be a start value")
        values[v.name] = (value, v.type)
    return values


def start_values_text(values: Mapping[str, tuple[object, str]]) -> str:
    """resources/start_values.txt: one 'name value' a line, as the binary parses it."""
    lines = ["# mapless_auv start values, one 'name value' a line, read by the FMU at fmi2Instantiate.",
             "# The FMU's GUID is derived from this file's bytes: an edited copy no longer matches it."]
    lines += [f"{name} {_fmt(value, vtype)}" for name, (value, vtype) in values.items()]
    return "\n".join(lines) + "\n"


def fmu_guid(start_text: str) -> str:
    """RFC 4122 version-5 UUID of the start-value file in the namespace of the binary's GUID
    (the same computation as fmi2Instantiate's, auv_uuid5 in plant/csrc/auv_sha1.c)."""
    return "{" + str(uuid.uuid5(uuid.UUID(guid()), start_text)) + "}"


def sources_guid() -> str:
    """The GUID CMakeLists.txt gives a build of the sources now in plant/csrc (MD5 of the files)."""
    h = hashlib.md5(b"".join((CSRC / f).read_bytes() for f in FMU_SOURCES + FMU_HEADERS)).hexdigest()
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:]}" + "}"


def _describe(values: Mapping[str, tuple[object, str]], with_sources: bool) -> tuple[str, str]:
    """(modelDescription.xml, start_values.txt) for the given start values."""
    start_text = start_values_text(values)
    rows = variables()
    units = sorted({v.unit for v in rows if v.unit})
    cosim = (f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true"'
             ' canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true"'
             ' canBeInstantiatedOnlyOncePerProcess="false" providesDirectionalDerivative="false"')
    if with_sources:  # FMI 2.0 section 4.3.1; sources/buildDescription.xml says the same for 2.0.4 and 3.0
        cosim_lines = [cosim + ">", "    <SourceFiles>",
                       *[f'      <File name="{f}"/>' for f in FMU_SOURCES], "    </SourceFiles>", "  </CoSimulation>"]
    else:
        cosim_lines = [cosim + "/>"]
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f"  modelName={quoteattr(MODEL_NAME)}",
        f'  guid="{fmu_guid(start_text)}"',
        '  description="Underactuated AUV of Eq. (1)-(9): two stern propellers, ten sonars, INS, collision and target detection"',
        f'  generationTool="mapless {__version__}"',
        '  variableNamingConvention="structured"',
        '  numberOfEventIndicators="0">',
        *cosim_lines,
        "  <UnitDefinitions>",
        *[f"    <Unit name={quoteattr(u)}/>" for u in units],
        "  </UnitDefinitions>",
        '  <LogCategories>',
        '    <Category name="logStatusError" description="errors: refused inputs, bad step sizes, bad parameters"/>',
        '    <Category name="logAll" description="everything"/>',
        '  </LogCategories>',
        f'  <DefaultExperiment startTime="0" stopTime="60" stepSize="{DEFAULT_STEP}"/>',
        "  <ModelVariables>",
    ]
    outputs = []
    for index, v in enumerate(rows, start=1):
        attrs = [f"name={quoteattr(v.name)}", f'valueReference="{v.vr}"', f"description={quoteattr(v.description)}"]
        if v.causality == "parameter":
            attrs += ['causality="parameter"', 'variability="fixed"', 'initial="exact"']
        elif v.causality == "input":
            attrs += ['causality="input"', 'variability="continuous"' if v.type == "Real" else 'variability="discrete"']
        else:
            attrs += ['causality="output"', 'variability="continuous"' if v.type == "Real" else 'variability="discrete"']
            outputs.append(index)
        type_attrs = []
        if v.type == "Real" and v.unit:
            type_attrs.append(f"unit={quoteattr(v.unit)}")
        if v.type == "Real" and math.isfinite(v.min):
            type_attrs.append(f'min="{_bound(v.min)}"')
        if v.type == "Real" and math.isfinite(v.max):
            type_attrs.append(f'max="{_bound(v.max)}"')
        if v.causality != "output":
            value, vtype = values[v.name]
            type_attrs.append(f"start={quoteattr(_fmt(value, vtype))}")
        lines.append(f"    <ScalarVariable {' '.join(attrs)}>")
        lines.append(f"      <{v.type} {' '.join(type_attrs)}/>")
        lines.append("    </ScalarVariable>")
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines), start_text


def model_description(start_values: Mapping[str, object] | None = None) -> str:
    """modelDescription.xml for the compiled core, with optional start-value overrides."""
    return _describe(declared_start_values(start_values), with_sources=False)[0]


def build_description() -> str:
    """sources/buildDescription.xml (FMI 3.0 section 2.5.1, adopted by FMI 2.0.4): one C99 file
    set; the standard's FMI 2.0 headers come from the importer, libm from the system."""
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiBuildDescription fmiVersion="3.0">',
        f'  <BuildConfiguration modelIdentifier="{MODEL_IDENTIFIER}" description="the FMU binary, from the C core">',
        '    <SourceFileSet language="C99">',
        *[f'      <SourceFile name="{f}"/>' for f in FMU_SOURCES],
        "    </SourceFileSet>",
        '    <Library name="m" external="true" description="the C math library (sqrt, sin, cos, log)"/>',
        "  </BuildConfiguration>",
        "</fmiBuildDescription>",
        "",
    ])


def _stage_sources(into: Path) -> Path:
    """The FMU's sources/ folder: the C core as built, and auv_guid.h with the binary's GUID."""
    built = guid()
    if sources_guid() != built:
        raise UserError(f"{CSRC}: the C sources changed since the plant library was built "
                        f"(GUID {sources_guid()} against {built}): rebuild it (make install) before writing sources")
    into.mkdir(parents=True, exist_ok=True)
    for f in FMU_SOURCES + FMU_HEADERS:
        shutil.copyfile(CSRC / f, into / f)
    (into / "auv_guid.h").write_text(f'/* the GUID of this build of the sources (CMakeLists.txt) */\n#define AUV_GUID "{built}"\n')
    (into / "buildDescription.xml").write_text(build_description())
    return into


def _fmi2_headers() -> str:
    import fmpy

    return os.path.join(os.path.dirname(fmpy.__file__), "c-code")


def build_win64(sources: Path, out: Path) -> Path:
    """Cross-compile the staged sources into the win64 DLL with mingw-w64."""
    cmd = [WIN64_CC, *WIN64_CFLAGS, "-I", str(sources), "-I", _fmi2_headers(),
           *[str(sources / f) for f in FMU_SOURCES], "-o", str(out), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise UserError(f"{WIN64_CC} failed to build the win64 binary: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    return out


def _new_file(directory: str, stem: str) -> str:
    """A new, empty file beside the target, created with mode 0666 less the umask (as any file
    a program writes), not the 0600 of tempfile."""
    while True:
        name = os.path.join(directory, f".{stem}.{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return name
        except FileExistsError:
            continue


def build_fmu(out_path: str, scenario=None, start_values: Mapping[str, object] | None = None,
              platforms: Iterable[str] | None = None) -> str:
    """Write the FMU; a scenario's obstacles, world and start pose become start values.

    `platforms` (default: this machine's binary only) may add "win64" (mingw-w64) and "source"
    (sources/ with buildDescription.xml)."""
    platforms = tuple(platforms) if platforms is not None else (_platform_dir(),)
    values = dict(scenario.plant_parameters()) if scenario is not None else {}
    values.update(start_values or {})
    declared = declared_start_values(values)
    xml, start_text = _describe(declared, with_sources="source" in platforms)
    out_path = os.path.abspath(out_path)
    if os.path.isdir(out_path):
        raise UserError(f"{out_path}: is a directory; name the .fmu file to write")
    directory = os.path.dirname(out_path) or "."
    os.makedirs(directory, exist_ok=True)
    tmp_name = _new_file(directory, os.path.basename(out_path))
    try:
        with tempfile.TemporaryDirectory() as work, zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.writestr(f"resources/{START_VALUES_FILE}", start_text.encode("utf-8"))
            native = _platform_dir()
            if native in platforms:
                system = native.rstrip("0123456789")
                z.write(library_path(), f"binaries/{native}/{MODEL_IDENTIFIER}{_SUFFIX[system]}")
            if "source" in platforms or "win64" in platforms:
                staged = _stage_sources(Path(work) / "sources")
                if "source" in platforms:
                    for f in sorted(staged.iterdir()):
                        z.write(f, f"sources/{f.name}")
                if "win64" in platforms and native != "win64":
                    dll = build_win64(staged, Path(work) / f"{MODEL_IDENTIFIER}.dll")
                    z.write(dll, f"binaries/win64/{MODEL_IDENTIFIER}.dll")
            here = os.path.dirname(os.path.abspath(__file__))
            doc = os.path.join(here, "..", "docs", "plant.md")
            if os.path.exists(doc):
                z.write(doc, "documentation/plant.md")
        os.replace(tmp_name, out_path)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return out_path


class PlantStepError(RuntimeError):
    """The FMU refused a step or an input; the message is the FMU's own log line."""


class FmuPlant:
    """One FMU instance driven through fmpy's FMU2Slave, with names instead of references.

    This is how the MAVLink plant-server runs the vehicle, and how tests compare the FMU with
    the batch path.
    """

    def __init__(self, fmu_path: str, parameters: Mapping[str, object] | None = None,
                 instance_name: str = "auv", step_size: float = DEFAULT_STEP, logger=None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.fmu_path = fmu_path
        self.md = read_model_description(fmu_path)
        self._unzipdir = extract(fmu_path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.step_size = step_size
        self.time = 0.0
        self.messages: list[str] = []

        def _log(component_env, name, status, category, message):
            text = message.decode(errors="replace") if isinstance(message, bytes) else str(message)
            self.messages.append(text)
            if logger:
                logger(text)

        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        self.fmu.instantiate(loggingOn=False, callbacks=self._callbacks(_log))
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set(name, value)
        self.fmu.exitInitializationMode()
        self.output_names = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self._out_real = [self.vars[n].valueReference for n in self.output_names if self.vars[n].type == "Real"]
        self._out_bool = [self.vars[n].valueReference for n in self.output_names if self.vars[n].type == "Boolean"]

    def _callbacks(self, fn):
        """fmpy's callbacks with our logger (kept referenced on self: ctypes must not free it)."""
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(fn)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(cb))  # formats the FMU's printf-style messages
        self._cb = cb
        return cb

    def set(self, name: str, value) -> None:
        v = self.vars.get(name)
        if v is None:
            raise UserError(f"{self.fmu_path}: no variable '{name}'")
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[v.type]
        conv = {"Real": float, "Integer": int, "Boolean": bool, "String": str}[v.type]
        setter([v.valueReference], [conv(value)])

    def get(self, name: str):
        v = self.vars[name]
        getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                  "Boolean": self.fmu.getBoolean, "String": self.fmu.getString}[v.type]
        return getter([v.valueReference])[0]

    def set_inputs(self, **inputs: float) -> None:
        names = list(inputs)
        try:
            self.fmu.setReal([self.vars[n].valueReference for n in names], [float(inputs[n]) for n in names])
        except Exception as exc:
            raise PlantStepError(f"{os.path.basename(self.fmu_path)}: inputs refused: "
                                 f"{self.messages[-1] if self.messages else exc}") from exc

    def step(self, h: float | None = None) -> None:
        h = self.step_size if h is None else h
        try:
            self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        except Exception as exc:
            raise PlantStepError(f"{os.path.basename(self.fmu_path)}: doStep({h}) refused: "
                                 f"{self.messages[-1] if self.messages else exc}") from exc
        self.time += h

    def outputs(self) -> dict[str, float]:
        values = dict(zip([n for n in self.output_names if self.vars[n].type == "Real"], self.fmu.getReal(self._out_real)))
        values.update(zip([n for n in self.output_names if self.vars[n].type == "Boolean"],
                          [float(b) for b in self.fmu.getBoolean(self._out_bool)]))
        return values

    def output_vector(self, names) -> np.ndarray:
        out = self.outputs()
        return np.array([out[n] for n in names])

    def close(self) -> None:
        if getattr(self, "fmu", None) is not None:
            try:
                self.fmu.terminate()
            finally:
                self.fmu.freeInstance()
                self.fmu = None
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def fmu_start_values_from_scenario(scenario) -> dict:
    return dict(scenario.plant_parameters())


__all__ = ["build_fmu", "model_description", "FmuPlant", "PlantStepError", "MODEL_IDENTIFIER", "PLATFORMS",
           "available_platforms", "parse_platforms"]
