"""The FMI 2.0 co-simulation FMU: model description generated from the C core's variable
table, packaged with the compiled core, and driven through fmpy.

    build_fmu("AUV.fmu", scenario)   # the scenario's obstacles and start pose as start values
"""
from __future__ import annotations

import ctypes
import os
import platform
import shutil
import tempfile
import zipfile
from typing import Mapping
from xml.sax.saxutils import quoteattr

import numpy as np

from mapless import __version__
from mapless.errors import UserError
from mapless.plant.native import guid, library_path, variables

MODEL_IDENTIFIER = "mapless_auv"
MODEL_NAME = "mapless AUV (3-DOF, 10 sonars)"
DEFAULT_STEP = 0.5  # the policy's control period


def _platform_dir() -> str:
    bits = "64" if platform.architecture()[0] == "64bit" else "32"
    system = {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}[platform.system()]
    return f"{system}{bits}"


def _fmt(value, vtype: str) -> str:
    if vtype == "Real":
        return repr(float(value))
    if vtype == "Integer":
        return str(int(value))
    if vtype == "Boolean":
        return "true" if value else "false"
    return str(value)


def model_description(start_values: Mapping[str, object] | None = None) -> str:
    """modelDescription.xml for the compiled core, with optional start-value overrides."""
    start_values = dict(start_values or {})
    rows = variables()
    known = {v.name: v for v in rows}
    for name in start_values:
        if name not in known:
            raise UserError(f"FMU start value for unknown variable '{name}'")
        if known[name].causality == "output":
            raise UserError(f"FMU start value for '{name}': outputs have no start value")
    units = sorted({v.unit for v in rows if v.unit})
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f"  modelName={quoteattr(MODEL_NAME)}",
        f'  guid="{guid()}"',
        f'  description="Underactuated AUV of Eq. (1)-(9): two stern propellers, ten sonars, INS, collision and target detection"',
        f'  generationTool="mapless {__version__}"',
        '  variableNamingConvention="structured"',
        f'  numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" canHandleVariableCommunicationStepSize="true"'
        ' canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true"'
        ' canBeInstantiatedOnlyOncePerProcess="false" providesDirectionalDerivative="false"/>',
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
        if v.causality != "output":
            value = start_values.get(v.name, "" if v.type == "String" else v.start)
            type_attrs.append(f"start={quoteattr(_fmt(value, v.type))}")
        lines.append(f"    <ScalarVariable {' '.join(attrs)}>")
        lines.append(f"      <{v.type} {' '.join(type_attrs)}/>")
        lines.append("    </ScalarVariable>")
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def build_fmu(out_path: str, scenario=None, start_values: Mapping[str, object] | None = None) -> str:
    """Write the FMU; a scenario's obstacles, world and start pose become start values."""
    values = dict(scenario.plant_parameters()) if scenario is not None else {}
    values.update(start_values or {})
    xml = model_description(values)
    out_path = os.path.abspath(out_path)
    os.makedirs(os.path.dirname(out_path) or ".", exist_ok=True)
    suffix = {"Linux": ".so", "Darwin": ".dylib", "Windows": ".dll"}[platform.system()]
    with tempfile.NamedTemporaryFile(dir=os.path.dirname(out_path), suffix=".fmu.tmp", delete=False) as tmp:
        tmp_name = tmp.name
    try:
        with zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.write(library_path(), f"binaries/{_platform_dir()}/{MODEL_IDENTIFIER}{suffix}")
            here = os.path.dirname(os.path.abspath(__file__))
            doc = os.path.join(here, "..", "docs", "plant.md")
            if os.path.exists(doc):
                z.write(doc, "documentation/plant.md")
        shutil.move(tmp_name, out_path)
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


__all__ = ["build_fmu", "model_description", "FmuPlant", "PlantStepError", "MODEL_IDENTIFIER"]
