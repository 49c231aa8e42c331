"""Builds the plant FMU: FMI 2.0 co-simulation, sources included, binary for this platform.

    build_fmu(robot, "plant.fmu")

The archive holds modelDescription.xml, sources/ (the shared wrapper, the model file, the
generated dynamics and variable table: what fmpy or any importer needs to build it for another
platform) and binaries/<platform>/tvude_plant.so compiled here with gcc. The GUID is derived
from the content; same input, byte-identical FMU (sorted entries, fixed time stamps).
"""

from __future__ import annotations

import hashlib
import os
import platform
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import casadi as ca
import numpy as np
from tvude.codegen import __version__
from tvude.codegen.chain import model_hash
from tvude.codegen.emit import c_literal, c_preamble, emit_c_function, program
from tvude.codegen.errors import OutputError, ToolchainError
from tvude.codegen.model import Robot
from tvude.codegen.schedule import schedule
from tvude.codegen.spec import KINDS
from tvude.codegen.toolchain import HOST_FLAGS, compile_files, find_compiler

from .plant import MAX_DELAY, PLANT_PARAMS, build_plant, plant_values

# the binary: loops unrolled (the solves, RK4, the sensors: fewer instructions, the same bits)
PLANT_FLAGS = (*HOST_FLAGS, "-funroll-loops")
TEMPLATES = Path(__file__).parent / "templates"
MODEL_IDENTIFIER = "tvude_plant"
UNITS = ("1", "m", "rad", "rad/s", "rad/s2", "s", "kg", "kg.m2", "N", "N.m", "N.m.s/rad", "J")
TIP_NAMES = ["tip_x", "tip_y", "tip_z"] + [f"tip_R{r}{c}" for r in (1, 2, 3) for c in (1, 2, 3)]


@dataclass
class Var:
    name: str
    kind: str  # Real, Integer, Boolean
    causality: str  # parameter, input, output
    unit: str
    start: float | int | bool | None
    doc: str
    macro: str  # the C offset's name
    check: int = 0
    vr: int = 0


def variables(robot: Robot, values: dict) -> list[Var]:
    n, out = robot.n, []

    def per_joint(name, kind, caus, unit, vals, doc, check=0):
        for i in range(n):
            v = None if vals is None else vals[i]
            out.append(Var(f"{name}[{i + 1}]", kind, caus, unit, v,
                           f"{doc} ({robot.joint_names[i]})", f"{name.upper()}", check))

    for p in PLANT_PARAMS:
        kind = KINDS[p.kind][0]
        if p.per_joint:
            per_joint(p.name, kind, "parameter", p.unit, values[p.name], p.doc, int(p.check))
        else:
            out.append(Var(p.name, kind, "parameter", p.unit, values[p.name], p.doc,
                           p.name.upper(), int(p.check)))
    per_joint("tau", "Real", "input", "N.m", np.zeros(n), "commanded joint torque")
    per_joint("brake", "Boolean", "input", "", np.zeros(n, dtype=bool),
              "1: the joint's holding brake engaged (a friction torque up to brake_torque)")
    out.append(Var("payload_attached", "Boolean", "input", "", True,
                   "1: the payload is fixed to the tip", "PAYLOAD_ATTACHED"))
    for axis, unit, what in (("fx", "N", "force"), ("fy", "N", "force"), ("fz", "N", "force"),
                             ("mx", "N.m", "moment"), ("my", "N.m", "moment"),
                             ("mz", "N.m", "moment")):
        out.append(Var(f"wrench_{axis}", "Real", "input", unit, 0.0,
                       f"external {what} on the tip, base frame, at the tip point", "WRENCH"))
    per_joint("q", "Real", "output", "rad", None, "true joint position")
    per_joint("qd", "Real", "output", "rad/s", None, "true joint velocity")
    per_joint("q_meas", "Real", "output", "rad", None, "measured position (encoder)")
    per_joint("qd_meas", "Real", "output", "rad/s", None, "measured velocity (drive)")
    per_joint("tau_applied", "Real", "output", "N.m", None, "applied torque, after saturation")
    per_joint("d", "Real", "output", "N.m", None,
              "true lumped disturbance of eq. (5) against the nominal model")
    per_joint("stuck", "Boolean", "output", "", None, "joint held by stiction")
    for name in TIP_NAMES:
        unit = "m" if name in TIP_NAMES[:3] else "1"
        out.append(Var(name, "Real", "output", unit, None, "tip pose in the base frame", "TIP"))
    out.append(Var("kinetic_energy", "Real", "output", "J", None, "kinetic energy",
                   "KINETIC_ENERGY"))
    out.append(Var("potential_energy", "Real", "output", "J", None, "potential energy",
                   "POTENTIAL_ENERGY"))
    counters = {"Real": 0, "Integer": 0, "Boolean": 0}
    for v in out:
        v.vr = counters[v.kind]
        counters[v.kind] += 1
    return out


def _start_literal(v: Var) -> str:
    if v.kind == "Real":
        return c_literal(float(v.start or 0.0), False)
    return str(int(bool(v.start))) if v.kind == "Boolean" else str(int(v.start or 0))


def render_vars(vars_: list[Var], guid: str) -> str:
    prefix = {"Real": "R", "Integer": "I", "Boolean": "B"}
    caus = {"parameter": "0", "input": "1", "output": "2"}  # CAUS_* of model.h
    lines = ["/* Generated by tvude: the plant FMU's variables. Do not edit. */",
             "#ifndef MODEL_VARS_H", "#define MODEL_VARS_H", "",
             f'#define MODEL_GUID "{guid}"', f"#define MODEL_MAX_DELAY {MAX_DELAY}",
             *PLANT_PARAMS.c_check_macros("CHECK", kinds=("real",))]
    seen = set()
    for v in vars_:
        key = (v.kind, v.macro)
        if key not in seen:
            seen.add(key)
            lines.append(f"#define {prefix[v.kind]}_{v.macro} {v.vr}")
    for kind, lower in (("Real", "real"), ("Integer", "integer"), ("Boolean", "boolean")):
        group = [v for v in vars_ if v.kind == kind]
        lines.append(f"#define MODEL_N{prefix[kind]} {len(group)}")
        ctype = "double" if kind == "Real" else "int32_t"
        lines.append(f"static const {ctype} model_{lower}_start[] = {{"
                     + ", ".join(_start_literal(v) for v in group) + "};")
        lines.append(f"static const signed char model_{lower}_causality[] = {{"
                     + ", ".join(caus[v.causality] for v in group) + "};")
        lines.append(f"static const char *const model_{lower}_names[] = {{"
                     + ", ".join(f'"{v.name}"' for v in group) + "};")
        if kind == "Real":
            lines.append("static const signed char model_real_check[] = {"
                         + ", ".join(str(v.check) for v in group) + "};")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def render_gen(robot: Robot) -> tuple[str, str]:
    fns = build_plant(robot)
    progs = [schedule(program(f)) for f in (fns.bodies, fns.angles, fns.terms, fns.mass,
                                             fns.bias, fns.disturbance, fns.readouts, fns.ldl,
                                             fns.ldl_solve)]
    head = [f"/* Generated by tvude {__version__} (CasADi {ca.__version__}) from "
            f"{Path(robot.urdf_path).name}: the plant's dynamics. Do not edit. */",
            "#ifndef PLANT_GEN_H", "#define PLANT_GEN_H", "typedef double tvude_real;",
            f"#define PLANT_N {robot.n}"]
    src = ['#include "plant_gen.h"', ""] + c_preamble(progs, False)
    for prog in progs:
        proto, body = emit_c_function(prog, "plant_gen_", False)
        head.append(proto)
        src += [body, ""]
    head += ["#endif", ""]
    return "\n".join(head), "\n".join(src)


def _xml_value(v: Var) -> str:
    if v.kind == "Real":
        return repr(float(v.start))
    return "true" if (v.kind == "Boolean" and v.start) else ("false" if v.kind == "Boolean"
                                                            else str(int(v.start)))


def render_model_description(robot: Robot, vars_: list[Var], guid: str, sources: list[str],
                             digest: str) -> str:
    about = (f"The true {robot.name}: the nominal model perturbed, with friction, payload, "
             f"saturation and sensors (model sha256 {digest[:16]})")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName="{robot.name}_plant" '
           f'guid="{guid}" description={quoteattr(about)} '
           f'generationTool="tvude {__version__}" variableNamingConvention="structured" '
           'numberOfEventIndicators="0">',
           f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
           'canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" '
           'canBeInstantiatedOnlyOncePerProcess="false" canGetAndSetFMUstate="false" '
           'canSerializeFMUstate="false" providesDirectionalDerivative="false">',
           "    <SourceFiles>"]
    out += [f'      <File name="{s}"/>' for s in sources if s.endswith(".c")]
    out += ["    </SourceFiles>", "  </CoSimulation>", "  <UnitDefinitions>"]
    out += [f'    <Unit name="{u}"/>' for u in UNITS]
    out += ["  </UnitDefinitions>",
            '  <DefaultExperiment startTime="0" stopTime="5" stepSize="0.001"/>',
            "  <ModelVariables>"]
    for v in vars_:
        attrs = f'name="{v.name}" valueReference="{v.vr}" causality="{v.causality}"'
        if v.causality == "parameter":
            attrs += ' variability="fixed" initial="exact"'
        elif v.kind == "Real":
            attrs += ' variability="continuous"'
        else:
            attrs += ' variability="discrete"'
        if v.causality == "output":
            attrs += ' initial="calculated"'
        attrs += f" description={quoteattr(v.doc)}"
        unit = f' unit="{v.unit}"' if (v.kind == "Real" and v.unit) else ""
        start = f' start="{_xml_value(v)}"' if v.start is not None else ""
        out += [f"    <ScalarVariable {attrs}>", f"      <{v.kind}{unit}{start}/>",
                "    </ScalarVariable>"]
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    outputs = [i + 1 for i, v in enumerate(vars_) if v.causality == "output"]
    out += [f'      <Unknown index="{i}"/>' for i in outputs]
    out += ["    </Outputs>", "    <InitialUnknowns>"]
    out += [f'      <Unknown index="{i}"/>' for i in outputs]
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def platform_folder() -> str:
    machine = platform.machine().lower()
    if platform.system() == "Linux":
        return "linux64" if machine in ("x86_64", "amd64", "aarch64", "arm64") else "linux32"
    raise ToolchainError(f"building the plant binary on {platform.system()} is not supported here "
                         "(the FMU's sources/ build elsewhere)")


def fmi_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


SOURCES = ("fmi2_wrapper.c", "plant_model.c", "plant_gen.c", "model.h", "model_vars.h",
           "plant_gen.h")


def build_fmu(robot: Robot, out: str | Path, values: dict | None = None) -> Path:
    """Write the plant FMU to `out` (atomically; an existing file is replaced)."""
    values = plant_values(robot) if values is None else values
    out = Path(out)
    if out.is_dir():
        raise OutputError(f"{out}: is a folder; give the FMU's file name")
    if out.suffix != ".fmu":
        raise OutputError(f"{out}: the FMU's file name must end in .fmu")
    find_compiler("the plant binary")
    vars_ = variables(robot, values)
    digest = model_hash(robot.chain)
    gen_h, gen_c = render_gen(robot)
    texts = {"plant_gen.h": gen_h, "plant_gen.c": gen_c,
             "fmi2_wrapper.c": (TEMPLATES / "fmi2_wrapper.c").read_text(),
             "plant_model.c": (TEMPLATES / "plant_model.c").read_text(),
             "model.h": (TEMPLATES / "model.h").read_text()}
    # the GUID: a hash of everything but itself
    probe = render_vars(vars_, "") + render_model_description(robot, vars_, "", list(SOURCES),
                                                              digest)
    h = hashlib.sha256(probe.encode() + b"".join(texts[k].encode() for k in sorted(texts)))
    guid = "{" + str(uuid.UUID(bytes=h.digest()[:16])) + "}"
    texts["model_vars.h"] = render_vars(vars_, guid)
    with tempfile.TemporaryDirectory() as tmp:
        binary = Path(tmp) / f"{MODEL_IDENTIFIER}.so"
        compile_files(texts, [s for s in SOURCES if s.endswith(".c")], binary, PLANT_FLAGS,
                      "the plant", include=[fmi_headers()])
        entries = {"modelDescription.xml": render_model_description(
            robot, vars_, guid, list(SOURCES), digest).encode(),
            f"binaries/{platform_folder()}/{MODEL_IDENTIFIER}.so": binary.read_bytes()}
        for name in SOURCES:
            entries[f"sources/{name}"] = texts[name].encode()
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            part = out.with_name(f".{out.name}.part")
            with zipfile.ZipFile(part, "w") as zf:
                for name in sorted(entries):
                    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
                    info.compress_type = zipfile.ZIP_DEFLATED
                    info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
                    zf.writestr(info, entries[name])
            os.replace(part, out)
        except OSError as exc:
            raise OutputError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return out
