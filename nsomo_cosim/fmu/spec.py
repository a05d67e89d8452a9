"""The variable tables of the FMUs: one definition that writes both
``modelDescription.xml`` and the C header ``variables.h`` compiled into the FMU.

Value references are unique across types: Reals first (0 ...), then Integers,
then Booleans, in the order of the table.
"""

from __future__ import annotations

import hashlib
import uuid
from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

from ..errors import InputError, InputKeyError
from ..observer_params import (
    DISCRETIZATION_NUMBER,
    OBSERVER_TABLE,
    PAPER_TABLE1,
    QUADRATURE_NUMBER,
    QUADRATURES,
    gain_rows,
)

__all__ = ["Var", "ModelSpec", "observer_spec", "plant2dof_spec", "modelica_spec", "modelica_map_header",
           "modelDescription", "c_header", "variables_markdown"]

RULES = {"finite": "RULE_FINITE", "positive": "RULE_POSITIVE", "open_unit": "RULE_OPEN_UNIT",
         "nonneg": "RULE_NONNEG", "range": "RULE_RANGE"}
CAUS = {"parameter": "CAUS_PARAMETER", "input": "CAUS_INPUT", "output": "CAUS_OUTPUT", "local": "CAUS_LOCAL"}


@dataclass
class Var:
    name: str
    type: str  # Real | Integer | Boolean
    causality: str  # parameter | input | output | local
    start: float = 0.0
    unit: str | None = None
    description: str = ""
    rule: str = "finite"
    min: float | None = None
    max: float | None = None
    group: str = ""  # C macro group, e.g. "TAU" for tau[i]
    deps: tuple = ()  # for outputs: names of the inputs they depend on directly
    vr: int = -1


@dataclass
class ModelSpec:
    name: str
    description: str
    n: int
    vars: list = field(default_factory=list)
    n_state: int = 0
    sources: tuple = ()
    step_size: float = 1e-3
    defines: tuple = ()  # further lines of the generated C header (the observer table's numbers and layout)

    def __post_init__(self):
        order = [v for t in ("Real", "Integer", "Boolean") for v in self.vars if v.type == t]
        for i, v in enumerate(order):
            v.vr = i
        self.vars = order
        self.by_name = {v.name: v for v in self.vars}
        if len(self.by_name) != len(self.vars):
            raise InputError(f"{self.name}: duplicate variable names")

    def count(self, t):
        return sum(v.type == t for v in self.vars)

    @property
    def guid(self) -> str:
        text = "|".join(f"{v.name}:{v.type}:{v.causality}:{v.vr}" for v in self.vars)
        return "{" + str(uuid.UUID(hashlib.md5(f"{self.name}/{self.n}/{text}".encode()).hexdigest())) + "}"

    def vr(self, name) -> int:
        try:
            return self.by_name[name].vr
        except KeyError:
            raise InputKeyError(f"{self.name} has no variable {name!r}") from None


def _vec(prefix, group, n, start=0.0, **kw):
    starts = list(start) if isinstance(start, list | tuple) else [start] * n
    return [Var(f"{prefix}[{i + 1}]", group=group, start=starts[i], **kw) for i in range(n)]


def _p(x):
    return float(x) if hasattr(x, "__float__") else x


def observer_spec(n: int) -> ModelSpec:
    """The observer FMU for ``n`` joints (variable names as in the README)."""
    if not isinstance(n, int) or not 1 <= n <= 512:
        raise InputError(f"number of joints must be an integer in [1, 512], got {n!r}")
    T1 = PAPER_TABLE1
    R = "Real"
    v = []
    v += _vec("tau", "TAU", n, type=R, causality="input", unit="N.m", description="joint torque")
    v += _vec("p", "P", n, type=R, causality="input", unit="N.m.s", description="momentum M(q) dq")
    v += _vec("beta", "BETA", n, type=R, causality="input", unit="N.m", description="g(q) - C(q,dq)^T dq")
    v += _vec("rho", "RHO", n, type=R, causality="input", unit="N.m",
              description="known internal disturbance rho, e.g. friction compensation (eq. 4); 0 if unconnected")
    v += _vec("q", "Q", n, type=R, causality="input", unit="rad", description="joint position (threshold)")
    v += _vec("dq", "DQ", n, type=R, causality="input", unit="rad/s", description="joint velocity (threshold)")
    v += _vec("ddq", "DDQ", n, type=R, causality="input", unit="rad/s2", description="joint acceleration (threshold)")
    for i in range(n):
        v.append(Var(f"tau_ext[{i + 1}]", R, "output", unit="N.m", group="TAU_EXT",
                     description="estimated external torque r_k",
                     deps=(f"p[{i + 1}]", f"tau[{i + 1}]", f"beta[{i + 1}]", f"rho[{i + 1}]")))  # GM tustin
    for row in OBSERVER_TABLE:  # each observer's gains, from its row of the observer table
        for g in row.gains:
            start = getattr(T1[row.name], g.field) if row.name in T1 else getattr(row(), g.field)
            v += _vec(f"{row.name.lower()}.{g.field}", f"{row.name}_{g.field.upper()}", n, type=R,
                      causality="parameter", start=_p(start), unit=g.unit, rule=g.rule, description=g.description)
    for i in range(n):
        for j in range(5):
            v.append(Var(f"tvdt.theta[{i + 1},{j + 1}]", R, "parameter", group="THETA",
                         description="TVDT coefficient b_{j-1} of joint i, eq. (44)"))
    for nm, grp, start, what in (("w_min", "W_MIN", -1e300, "lower"), ("w_max", "W_MAX", 1e300, "upper")):
        for i in range(n):
            for j in range(5):
                v.append(Var(f"tvdt.{nm}[{i + 1},{j + 1}]", R, "parameter", start=start, group=grp,
                             description=f"{what} end of the identified range of feature j of joint i (clipped to it)"))
    v += _vec("tvdt.v_upper", "V_UPPER", n, type=R, causality="parameter", start=1.0, unit="N.m", rule="nonneg",
              description="upper margin v_i1, eq. (46)")
    v += _vec("tvdt.v_lower", "V_LOWER", n, type=R, causality="parameter", start=1.0, unit="N.m", rule="nonneg",
              description="lower margin v_i2, eq. (46)")
    v.append(Var("tvdt.gamma", R, "parameter", start=0.5, unit="s2/rad2", rule="positive", group="GAMMA",
                 description="gamma of exp(-gamma dq^2), eq. (43)"))
    v += _vec("threshold", "THRESHOLD", n, type=R, causality="parameter", start=1.0, unit="N.m", rule="nonneg",
              description="fixed threshold on |r| when the TVDT is disabled")
    v += _vec("p_hat", "P_HAT", n, type=R, causality="local", unit="N.m.s",
              description="momentum estimate (GM tustin, a quadrature other than 0: its part known before the next "
              "sample's inputs)")
    v += _vec("sigma", "SIGMA", n, type=R, causality="local", unit="N.m", description="SOMO integral state")
    numbers = [row.number for row in OBSERVER_TABLE]
    v.append(Var("observer", "Integer", "parameter", start=OBSERVER_TABLE[-1].number, rule="range", min=min(numbers),
                 max=max(numbers), group="OBSERVER",
                 description=", ".join(f"{row.number} {row.name}" for row in OBSERVER_TABLE)))
    v.append(Var("discretization", "Integer", "parameter", start=0, rule="range", min=0, max=3,
                 group="DISCRETIZATION", description="0 euler (eqs. 14-18 explicit), 1 implicit (SOMO, NSOMO), "
                 "2 exact (GM, NSOMO) / 3 tustin (GM); see docs/fmu.md"))
    v.append(Var("quadrature", "Integer", "parameter", start=0, rule="range", min=0, max=2,
                 group="QUADRATURE", description="how tau, beta, rho enter the momentum over a step: 0 rectangle "
                 "(the paper's), 1 held-torque (tau held, beta and rho trapezoidal), 2 trapezoid; see docs/fmu.md"))
    all_inputs = tuple(x.name for x in v if x.causality == "input" and x.group in ("P", "Q", "DQ", "DDQ"))
    v.append(Var("collided_link", "Integer", "output", group="COLLIDED_LINK", deps=all_inputs,
                 description="eq. (50): highest flagged joint, 0 = none"))
    v.append(Var("tvdt.enabled", "Boolean", "parameter", start=0, group="TVDT_ENABLED",
                 description="use the TVDT envelope (else the fixed thresholds)"))
    v.append(Var("somo.full_residual", "Boolean", "parameter", start=0, group="SOMO_FULL",
                 description="SOMO estimate = full correction (T term + sigma) instead of sigma"))
    for i in range(n):
        v.append(Var(f"collision[{i + 1}]", "Boolean", "output", group="COLLISION",
                     deps=(f"p[{i + 1}]", f"q[{i + 1}]", f"dq[{i + 1}]", f"ddq[{i + 1}]"),
                     description="indicator eq. (49)"))
    return ModelSpec("nsomo_observer", f"GM/SOMO/NSOMO momentum observer with TVDT detection, {n} joints", n, v,
                     n_state=10 * n + 6,  # model.c's ST_* slots
                     sources=("fmi2_glue.c", "model.c"), defines=observer_defines())


def observer_defines() -> tuple[str, ...]:
    """The C side of the observer table (:data:`~nsomo_cosim.observer_params.OBSERVER_TABLE`), for the
    generated ``variables.h``: ``OBS_<NAME>``, ``DISC_<NAME>``, ``QUAD_<NAME>`` numbers, the quadrature weights,
    which discretisations each observer accepts (``OBS_DISC_MASK``, with the names and the accepted list for
    the error message) and the gain layout of the whole-log runs (``N_GAIN_ROWS``, ``GAIN_ROW_VRS``)."""
    top = max(row.number for row in OBSERVER_TABLE) + 1
    names, mask, text = ['""'] * top, ["0"] * top, ['""'] * top
    lines = [f"#define OBS_{row.name} {row.number}" for row in OBSERVER_TABLE]
    lines += [f"#define DISC_{d.upper()} {i}" for d, i in DISCRETIZATION_NUMBER.items()]
    lines += [f"#define QUAD_{q.upper().replace('-', '_')} {i}" for q, i in QUADRATURE_NUMBER.items()]
    for row in OBSERVER_TABLE:
        names[row.number] = f'"{row.name}"'
        mask[row.number] = str(sum(1 << DISCRETIZATION_NUMBER[d] for d in row.discretizations))
        text[row.number] = '"' + ", ".join(f"{DISCRETIZATION_NUMBER[d]} {d}" for d in row.discretizations) + '"'
    wt = ", ".join(repr(QUADRATURES[q][0]) for q in QUADRATURE_NUMBER)
    wb = ", ".join(repr(QUADRATURES[q][1]) for q in QUADRATURE_NUMBER)
    rows = gain_rows(OBSERVER_TABLE)
    vrs = ", ".join(f"VR_{kind}_{field.upper()}" for kind, field in rows)
    lines += [f"#define N_OBS_NUMBERS {top}",
              f"static const char *const OBS_NAME[{top}] = {{{', '.join(names)}}};",
              f"static const int OBS_DISC_MASK[{top}] = {{{', '.join(mask)}}};",
              f"static const char *const OBS_DISC_TEXT[{top}] = {{{', '.join(text)}}};",
              f"#define N_QUAD {len(QUADRATURE_NUMBER)}",
              "/* quadrature -> weight of tau_k, of beta_k + rho_k (QUADRATURES) */",
              f"static const double QUAD_WT[{len(QUADRATURE_NUMBER)}] = {{{wt}}};",
              f"static const double QUAD_WB[{len(QUADRATURE_NUMBER)}] = {{{wb}}};",
              f"#define N_GAIN_ROWS {len(rows)}",
              f"#define GAIN_ROW_VRS {{{vrs}}}"]
    return tuple(lines)


def plant2dof_spec() -> ModelSpec:
    """The variable table of the 2-DOF plant FMU (eqs. 51-52, RK4 with substeps, optional built-in PD + gravity
    controller and the Section 5 disturbance)."""
    R = "Real"
    n = 2
    v = []
    v += _vec("tau", "TAU", n, type=R, causality="input", unit="N.m", description="joint torque (held)")
    v += _vec("tau_ext_in", "TAU_EXT_IN", n, type=R, causality="input", unit="N.m",
              description="external torque (held)")
    for name, grp, unit, desc in (("q", "Q", "rad", "joint position"), ("dq", "DQ", "rad/s", "joint velocity"),
                                  ("ddq", "DDQ", "rad/s2", "acceleration (left limit)"),
                                  ("p", "P", "N.m.s", "true momentum M(q) dq"),
                                  ("beta", "BETA", "N.m", "true g(q) - C^T dq"),
                                  ("tau_ext", "TAU_EXT", "N.m", "built-in disturbance at t"),
                                  ("tau_cmd", "TAU_CMD", "N.m", "built-in PD + gravity command for the next step")):
        v += _vec(name, grp, n, type=R, causality="output", unit=unit, description=desc)
    for name, start, unit, rule in (("m1", 0.55, "kg", "positive"), ("m2", 0.55, "kg", "positive"),
                                    ("rc1", 0.18, "m", "positive"), ("rc2", 0.18, "m", "positive"),
                                    ("r1", 0.36, "m", "positive"), ("g", 9.81, "m/s2", "nonneg"),
                                    ("disturbance.amplitude", 5.0, "N.m", "finite"),
                                    ("disturbance.omega", 1.0, "rad/s", "positive")):
        v.append(Var(name, R, "parameter", start=start, unit=unit, rule=rule,
                     group=name.upper().replace(".", "_"), description="eq. (52)" if "." not in name else
                     "Section 5 disturbance [a sin(w t), a sgn(sin(w t))]"))
    v += _vec("controller.Kp", "KP", n, type=R, causality="parameter", start=[100.0, 50.0], unit="N.m/rad",
              rule="nonneg", description="built-in PD gain")
    v += _vec("controller.Kd", "KD", n, type=R, causality="parameter", start=[8.0, 1.3], unit="N.m.s/rad",
              rule="nonneg", description="built-in PD gain")
    v.append(Var("trajectory.amplitude", R, "parameter", start=1.0, unit="rad", group="TRAJ_A",
                 description="q_d = a sin(w t)"))
    v.append(Var("trajectory.omega", R, "parameter", start=1.0, unit="rad/s", group="TRAJ_W",
                 description="q_d = a sin(w t)"))
    v += _vec("q0", "Q0", n, type=R, causality="parameter", unit="rad", description="initial position")
    v += _vec("dq0", "DQ0", n, type=R, causality="parameter", unit="rad/s", description="initial velocity")
    v.append(Var("substeps", "Integer", "parameter", start=4, rule="range", min=1, max=10000, group="SUBSTEPS",
                 description="RK4 substeps per doStep"))
    v.append(Var("disturbance.paper", "Boolean", "parameter", start=0, group="DIST_PAPER",
                 description="apply the Section 5 disturbance inside the integrator (exact at its jumps)"))
    v.append(Var("controller.enabled", "Boolean", "parameter", start=0, group="CTRL_ENABLED",
                 description="add the built-in PD + gravity command (held over the step) to the input tau"))
    return ModelSpec("nsomo_plant2dof", "2-DOF arm of eqs. (51)-(52), RK4 with substeps", n, v, n_state=4 + 2 + 2,
                     sources=("fmi2_glue.c", "model.c"))


#: units of the Modelica models' variables, by name (as the observer FMU's)
MODELICA_UNITS = {"tau": "N.m", "p": "N.m.s", "beta": "N.m", "rho": "N.m", "tau_ext": "N.m", "u": "N.m",
                  "p_hat": "N.m.s", "sigma": "N.m", "K": "1/s", "Q": "N.m/s", "alpha": "1/(N.m.s)"}


def modelica_spec(parts: dict) -> ModelSpec:
    """The variable table of an observer FMU generated from the Modelica source (see
    :func:`nsomo_cosim.modelica.fmu_parts`): its inputs, outputs and per-joint parameters with the source's
    defaults, named as the hand-written observer FMU's (``tau[i]``, ``tau_ext[i]``, ...), and its states as locals."""
    R = "Real"
    name, n = parts["name"], parts["n"]
    unit = MODELICA_UNITS.get
    inputs = tuple(f"{b}[{i + 1}]" for b, sz in parts["inputs"] for i in range(sz))
    v = [Var(x, R, "input", unit=unit(x.split("[")[0]), group="IN_" + x.split("[")[0].upper(),
             description="input (Modelica)") for x in inputs]
    for b, sz in parts["outputs"]:
        v += [Var(f"{b}[{i + 1}]", R, "output", unit=unit(b), group=f"OUT_{b.upper()}", description="output (Modelica)",
                  deps=inputs) for i in range(sz)]
    for b, values in parts["parameters"]:
        if b != "n":  # structural: fixed when the FMU is generated
            v += [Var(f"{b}[{i + 1}]", R, "parameter", start=x, unit=unit(b), group=f"PAR_{b.upper()}",
                      description="parameter (Modelica)") for i, x in enumerate(values)]
    outputs = {b for b, _ in parts["outputs"]}
    for b, sz in parts["states"]:
        if b not in outputs:
            v += [Var(f"{b}[{i + 1}]", R, "local", unit=unit(b), group=f"X_{b.upper()}", description="state (Modelica)")
                  for i in range(sz)]
    nx = sum(sz for _, sz in parts["states"])
    return ModelSpec(f"nsomo_mo_{name.lower()}", f"NsomoCosim.{name} from the Modelica source (pymoca, CasADi C code)",
                     n, v, n_state=2 * nx + 1,
                     sources=("fmi2_glue.c", "model.c", "model_gen.c"))


def modelica_map_header(spec: ModelSpec, parts: dict) -> str:
    """``model_map.h``: the generated CasADi function's arguments ``(t, x, u, p)`` and outputs in the FMU's value
    references (the structural ``n`` as a fixed value)."""
    from ..modelica import X_FROM_INPUT

    u = [spec.vr(f"{b}[{i + 1}]") for b, sz in parts["inputs"] for i in range(sz)]
    y = [spec.vr(f"{b}[{i + 1}]") for b, sz in parts["outputs"] for i in range(sz)]
    p = [-1 if b == "n" else spec.vr(f"{b}[{i + 1}]") for b, vals in parts["parameters"] for i in range(len(vals))]
    fixed = [x for _, vals in parts["parameters"] for x in vals]
    offset, off = {}, 0
    for b, sz in parts["inputs"]:
        offset[b], off = off, off + sz
    xs = [spec.by_name[f"{b}[{i + 1}]"].vr if f"{b}[{i + 1}]" in spec.by_name else -1
          for b, sz in parts["states"] for i in range(sz)]
    xfrom = [offset[X_FROM_INPUT[b]] + i if X_FROM_INPUT.get(b) in offset else -1
             for b, sz in parts["states"] for i in range(sz)]

    def arr(ctype, name, vals):
        return f"static const {ctype} {name}[{max(len(vals), 1)}] = {{{', '.join(map(str, vals)) or '0'}}};"

    w = parts["work"]
    return "\n".join([
        "/* generated by nsomo_cosim.fmu.spec: do not edit */", "#ifndef NSOMO_MODEL_MAP_H",
        "#define NSOMO_MODEL_MAP_H", '#include "model_gen.h"', f'#define MODEL_NAME "{spec.name}"',
        f"#define MO_RHS {parts['function']}", f"#define NX {len(xs)}", f"#define NU {len(u)}", f"#define NY {len(y)}",
        f"#define NP {len(p)}", f"#define MO_SZ_ARG {w['arg']}", f"#define MO_SZ_RES {w['res']}",
        f"#define MO_SZ_IW {w['iw']}", f"#define MO_SZ_W {w['w']}", arr("int", "MO_VR_U", u), arr("int", "MO_VR_Y", y),
        arr("int", "MO_VR_P", p), arr("double", "MO_P_FIXED", [repr(float(x)) for x in fixed]),
        arr("int", "MO_X_FROM_U", xfrom), arr("int", "MO_VR_X", xs), "#endif", ""])


# ------------------------------------------------------------------------------------------------
def _attr(k, v):
    return f" {k}={quoteattr(str(v))}"


UNITS = {
    "N.m": dict(kg=1, m=2, s=-2), "N.m.s": dict(kg=1, m=2, s=-1), "rad": dict(rad=1), "rad/s": dict(rad=1, s=-1),
    "rad/s2": dict(rad=1, s=-2), "1/s": dict(s=-1), "N.m/s": dict(kg=1, m=2, s=-3), "kg": dict(kg=1),
    "m": dict(m=1), "m/s2": dict(m=1, s=-2), "s2/rad2": dict(s=2, rad=-2), "1/(N.m.s)": dict(kg=-1, m=-2, s=1),
    "N.m/rad": dict(kg=1, m=2, s=-2, rad=-1), "N.m.s/rad": dict(kg=1, m=2, s=-1, rad=-1),
}


def _fmt_num(x):
    return repr(float(x))


def modelDescription(spec: ModelSpec) -> str:
    """``modelDescription.xml`` (FMI 2.0, co-simulation, structured names)."""
    units = sorted({v.unit for v in spec.vars if v.unit})
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<fmiModelDescription fmiVersion="2.0"' + _attr("modelName", spec.name) + _attr("guid", spec.guid)
           + _attr("description", spec.description) + ' generationTool="nsomo-cosim"'
           ' variableNamingConvention="structured" numberOfEventIndicators="0">',
           '  <CoSimulation' + _attr("modelIdentifier", spec.name)
           + ' canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true"'
           ' canSerializeFMUstate="false" providesDirectionalDerivative="false" canInterpolateInputs="false"'
           ' maxOutputDerivativeOrder="0" canBeInstantiatedOnlyOncePerProcess="false"'
           ' canNotUseMemoryManagementFunctions="true">',
           '    <SourceFiles>']
    out += [f'      <File name="{s}"/>' for s in spec.sources]
    out += ['    </SourceFiles>', '  </CoSimulation>']
    if units:  # the schema wants at least one Unit inside UnitDefinitions
        out.append('  <UnitDefinitions>')
        for u in units:
            dims = "".join(_attr(k, e) for k, e in UNITS[u].items())
            out.append(f'    <Unit name={quoteattr(u)}><BaseUnit{dims}/></Unit>')
        out.append('  </UnitDefinitions>')
    out += ['  <LogCategories>',
            '    <Category name="logStatusError" description="errors: refused calls and values"/>',
            '    <Category name="logStatusWarning"/>', '    <Category name="logAll"/>', '  </LogCategories>',
            f'  <DefaultExperiment startTime="0.0" stopTime="20.0" stepSize="{_fmt_num(spec.step_size)}"/>',
            '  <ModelVariables>']
    index = {}
    for i, v in enumerate(spec.vars, start=1):
        index[v.name] = i
        variability = "fixed" if v.causality == "parameter" else ("discrete" if v.type != "Real" else "continuous")
        initial = ""
        if v.causality == "parameter":
            initial = ' initial="exact"'
        elif v.causality in ("output", "local"):
            initial = ' initial="calculated"'
        attrs = _attr("name", v.name) + _attr("valueReference", v.vr) + _attr("causality", v.causality)
        attrs += _attr("variability", variability) + initial + _attr("description", v.description)
        out.append(f"    <!-- index {i} -->")
        out.append(f"    <ScalarVariable{attrs}>")
        has_start = v.causality in ("parameter", "input")
        if v.type == "Real":
            a = (_attr("unit", v.unit) if v.unit else "") + (_attr("start", _fmt_num(v.start)) if has_start else "")
            out.append(f"      <Real{a}/>")
        elif v.type == "Integer":
            a = (_attr("min", int(v.min)) if v.min is not None else "") + (
                _attr("max", int(v.max)) if v.max is not None else "")
            a += _attr("start", int(v.start)) if has_start else ""
            out.append(f"      <Integer{a}/>")
        else:
            a = _attr("start", "true" if v.start else "false") if has_start else ""
            out.append(f"      <Boolean{a}/>")
        out.append("    </ScalarVariable>")
    out += ['  </ModelVariables>', '  <ModelStructure>', '    <Outputs>']
    outputs = [v for v in spec.vars if v.causality == "output"]
    for v in outputs:
        deps = " ".join(str(index[d]) for d in v.deps)
        out.append(f'      <Unknown index="{index[v.name]}" dependencies="{deps}"/>')
    out += ['    </Outputs>', '    <InitialUnknowns>']
    for v in outputs:
        out.append(f'      <Unknown index="{index[v.name]}"/>')
    out += ['    </InitialUnknowns>', '  </ModelStructure>', '</fmiModelDescription>', '']
    return "\n".join(out)


def c_header(spec: ModelSpec) -> str:
    """``variables.h``: counts, GUID, value-reference macros and the variable table."""
    nr, ni, nb = spec.count("Real"), spec.count("Integer"), spec.count("Boolean")
    lines = ["/* generated by nsomo_cosim.fmu.spec: do not edit */", "#ifndef NSOMO_VARIABLES_H",
             "#define NSOMO_VARIABLES_H", f"#define MODEL_GUID \"{spec.guid}\"",
             f"#ifndef NJ\n#define NJ {spec.n}\n#endif",
             f"#define N_REAL {nr}", f"#define N_INT {ni}", f"#define N_BOOL {nb}", f"#define N_STATE {spec.n_state}"]
    first = {}
    for v in spec.vars:
        first.setdefault((v.type, v.group), v.vr)
    for (t, g), vr in first.items():
        if not g:
            continue
        if t == "Real":
            lines.append(f"#define VR_{g} {vr}")
        elif t == "Integer":
            lines.append(f"#define IX_{g} {vr - nr}")
        else:
            lines.append(f"#define BX_{g} {vr - nr - ni}")

    def table(t, cname):
        rows = [v for v in spec.vars if v.type == t]
        if not rows:
            return [f"static const VarInfo {cname}[1] = {{{{0}}}};"]
        body = [f"    {{\"{v.name}\", {CAUS[v.causality]}, {RULES[v.rule]}, {_fmt_num(v.start)}, "
                f"{_fmt_num(v.min if v.min is not None else 0)}, {_fmt_num(v.max if v.max is not None else 0)}}},"
                for v in rows]
        return [f"static const VarInfo {cname}[{len(rows)}] = {{"] + body + ["};"]

    lines += table("Real", "REAL_VARS") + table("Integer", "INT_VARS") + table("Boolean", "BOOL_VARS")
    lines += [*spec.defines, "#endif", ""]
    return "\n".join(lines)


def variables_markdown(spec: ModelSpec) -> str:
    """The variable table of an FMU as Markdown, one row per variable group (``tau[1..n]`` is one row),
    generated from the same table as ``modelDescription.xml`` and ``variables.h``."""
    import re

    rows, seen = [], {}
    for v in spec.vars:
        base = re.sub(r"\[[\d,]+\]$", "", v.name)
        idx = re.search(r"\[([\d,]+)\]$", v.name)
        key = (base, v.type, v.causality)
        if key in seen:
            seen[key]["count"] += 1
            continue
        seen[key] = {"count": 1, "v": v, "base": base, "dims": idx.group(1).count(",") + 1 if idx else 0}
        rows.append(key)
    out = [f"Variables of `{spec.name}` (n = {spec.n}, i = 1..n, j = 1..5; generated from "
           "`nsomo_cosim/fmu/spec.py` by `nsomo-cosim fmu variables`).", "",
           "| variable | type | causality | unit | start | range | description |", "|---|---|---|---|---|---|---|"]
    for key in rows:
        d = seen[key]
        v = d["v"]
        name = d["base"] + {0: "", 1: "[i]", 2: "[i,j]"}[d["dims"]]
        rng = "" if v.min is None and v.max is None else f"[{_fmt_num(v.min) if v.min is not None else ''}, " \
              f"{_fmt_num(v.max) if v.max is not None else ''}]"
        start = ("" if v.causality in ("input", "output") and v.start == 0 else
                 str(bool(v.start)).lower() if v.type == "Boolean" else
                 str(int(v.start)) if v.type == "Integer" else f"{v.start:g}")
        desc = v.description.replace("|", "\\|")
        out.append(f"| `{name}` | {v.type} | {v.causality} | {v.unit or ''} | {start} | {rng} | {desc} |")
    return "\n".join(out) + "\n"
