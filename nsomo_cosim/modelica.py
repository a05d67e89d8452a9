"""The Modelica sources (``fmus/modelica/NsomoCosim.mo``) compiled here through pymoca to CasADi.

``NsomoCosim`` holds the NRL as a function (eq. 17), GM, SOMO and NSOMO as blocks with the observer FMU's
signal names (inputs ``tau``, ``p``, ``beta``, ``rho``; output ``tau_ext``), the TVDT envelope (eqs. 43-46)
and the 2-DOF arm of eqs. (51)-(52) with the Section 5 disturbance. pymoca turns a model into a DAE residual
``F(t, x, der(x), z, u, p) = 0``; every model here is affine in ``(der(x), z)``, so :class:`CompiledModel`
solves that linear system symbolically once and gives the explicit right-hand side and outputs as one
CasADi function. :meth:`CompiledModel.euler` integrates a model at a fixed or irregular step: for the
observers that is the package's discrete update (``discretization="euler"``), which the tests check.

Three defects of pymoca 0.12 are worked around here, not in the Modelica source (which stays to the
specification): a ``/`` inside a ``for`` equation maps to Python 2's ``__div__``; a function inside a
package gets a dotted name that CasADi refuses; and a component whose type is a short connector class
(``connector RealInput = input Real``, the Modelica Standard Library's form of the package's ports) is lost from
the flat model, so :func:`pymoca_source` writes those ports as the ``input Real`` / ``output Real`` they stand for.
"""

from __future__ import annotations

import re
from functools import cache

import casadi as ca
import numpy as np

from .errors import InputError
from .resources import fmu_sources

__all__ = ["source_path", "check_structure", "pymoca_source", "compile_model", "CompiledModel", "MODELS", "fmu_parts",
           "X_FROM_INPUT", "observer_model", "correction"]

#: the models of the package
MODELS = ("ReachingLaws", "GM", "SOMO", "NSOMO", "TVDT", "TwoLinkArm")


def source_path():
    """The package's Modelica source."""
    return fmu_sources() / "modelica" / "NsomoCosim.mo"


_CONNECTORS = {"RealInput": "input Real", "RealOutput": "output Real"}
_RESTRICTED = r"(?:model|block|function|package|connector|record|type|class|operator)"


def check_structure(text: str, path="the Modelica source") -> str:
    """Refuse a source whose class definitions do not close as they open (``model NSOMO ... end NSOMOX;``, an
    ``end`` too many or too few), naming the class and the line; pymoca does not check the names after ``end``.
    Comments and strings are skipped; short definitions (``connector RealInput = input Real``) have no ``end``.
    Returns ``text``."""
    def blank(m):  # keep the line numbers
        return re.sub(r"[^\n]", " ", m.group(0))

    code = re.sub(r'"(?:[^"\\]|\\.)*"|//[^\n]*|/\*.*?\*/', blank, text, flags=re.S)
    if not code.strip():
        raise InputError(f"{path} is empty")
    token = re.compile(rf"\b(?:(?:(?:partial|encapsulated|expandable|impure|pure|operator)\s+)*({_RESTRICTED})\s+(\w+)"
                       rf"(\s*=)?|end\s+(\w+)\s*;)")
    stack = []
    for m in token.finditer(code):
        line = code.count("\n", 0, m.start()) + 1
        kind, name, short, end = m.groups()
        if end is not None:
            if end in ("for", "if", "while", "when"):
                continue
            if not stack:
                raise InputError(f"{path}, line {line}: 'end {end};' closes no class")
            open_name, open_line = stack.pop()
            if end != open_name:
                raise InputError(f"{path}, line {line}: 'end {end};' closes {open_name!r} (opened at line "
                                 f"{open_line}); write 'end {open_name};'")
        elif not short and not (kind == "type" and code[m.end():].lstrip().startswith("=")):
            stack.append((name, line))
    if stack:
        name, line = stack[-1]
        raise InputError(f"{path}: class {name!r} (line {line}) has no 'end {name};'")
    return text


def pymoca_source(text: str) -> str:
    """The package's source as pymoca 0.12 takes it: the short connector classes ``RealInput`` / ``RealOutput``
    removed and their components declared as the ``input Real`` / ``output Real`` they are (module docstring)."""
    for name, prefix in _CONNECTORS.items():
        text, found = re.subn(rf"\n[ \t]*connector {name} = {prefix}\b[^;]*;", "", text)
        if found != 1:
            raise InputError(f"the Modelica source must declare connector {name} = {prefix} once (found {found})")
        text = re.sub(rf"\b(NsomoCosim\.)?{name}\b", prefix, text)
    return text


def _fix_pymoca():
    from pymoca.backends.casadi import generator

    generator.OP_MAP["/"] = "__truediv__"
    if not getattr(generator.Generator.get_function, "_undotted", False):
        original = generator.Generator.get_function

        def get_function(self, function_name):
            tree = self.root.classes.get(function_name)
            if tree is not None:
                tree.name = tree.name.replace(".", "_")
            return original(self, function_name)

        get_function._undotted = True
        generator.Generator.get_function = get_function


def compile_model(name: str, n: int | None = None):
    """``NsomoCosim.<name>`` as a pymoca CasADi model; ``n`` joints for the observers (default the source's 2).
    Compiled once per model, joint count and source text (an edited source is compiled anew)."""
    if name not in MODELS:
        raise InputError(f"unknown Modelica model {name!r}; choose one of {list(MODELS)}")
    path = source_path()
    from ._files import read_text

    return _compile(name, n, read_text(path, "Modelica source"), str(path))


@cache
def _compile(name: str, n: int | None, text: str, path: str):
    import pymoca.parser
    from pymoca.backends.casadi.generator import generate

    text = check_structure(text, path)
    text = pymoca_source(text)
    target = f"NsomoCosim.{name}"
    if n is not None:
        if name == "TwoLinkArm" or not isinstance(n, int) or n < 1:
            raise InputError(f"n must be a positive integer for an observer model, got {n!r} for {name}")
        text += f"\nmodel {name}_{n}\n  extends NsomoCosim.{name}(n = {n});\nend {name}_{n};\n"
        target = f"{name}_{n}"
    _fix_pymoca()
    from pymoca.parser import ModelicaSyntaxError
    from pymoca.tree import InstantiationError, ModelicaSemanticError

    try:
        return generate(pymoca.parser.parse(text), target)
    except ModelicaSyntaxError as exc:
        raise InputError(f"Modelica source {path}: syntax error: {' '.join(str(exc).split())}") from None
    except (InstantiationError, ModelicaSemanticError) as exc:
        raise InputError(f"Modelica source {path}: {' '.join(str(exc).split())}") from None
    except KeyError as exc:  # pymoca's generator meets a name no declaration gives
        raise InputError(f"Modelica source {path}: {name} uses {exc}, which nothing declares") from None


class CompiledModel:
    """A compiled model as ``(der(x), y) = f(t, x, u, p)``.

    Parameters
    ----------
    name : one of :data:`MODELS`.
    n : joints (observers).
    **parameters : values replacing the source's defaults, by parameter name (arrays for per-joint ones).
    """

    def __init__(self, name: str, n: int | None = None, **parameters):
        m = compile_model(name, n)
        self.name = name
        self.states = [str(s.symbol) for s in m.states]
        self.inputs = [str(s.symbol) for s in m.inputs]
        self.outputs = list(m.outputs)
        # in SX (the residual expanded), so that the Jacobian in the unknowns is structural: no derivative of
        # |x|^(1 - beta) or sqrt|x| at 0 is ever evaluated
        F = m.dae_residual_function.expand()
        sizes_in = [F.size_in(i) for i in range(F.n_in())]  # t, x, der(x), z, u, constants, parameters
        t, x, _, _, u, const, pp = (ca.SX.sym(f"a{i}", *sz) for i, sz in enumerate(sizes_in))
        nxd, nz = F.size_in(2)[0], F.size_in(3)[0]
        W = ca.SX.sym("w", nxd + nz)  # the unknowns (der(x), z) as one symbol
        res = F(t, x, W[:nxd], W[nxd:], u, const, pp)
        J = ca.jacobian(res, W)
        if ca.depends_on(J, W):
            raise InputError(f"{name}: the DAE is not affine in (der(x), z); not supported")
        sol = -ca.solve(J, ca.substitute(res, W, ca.DM.zeros(nxd + nz)))  # affine: one exact solve
        where, i, ix = {}, nxd, 0
        for s in m.alg_states:
            where[str(s.symbol)] = sol[i:i + int(s.symbol.numel())]
            i += int(s.symbol.numel())
        for s in m.states:
            where[str(s.symbol)] = x[ix:ix + int(s.symbol.numel())]
            ix += int(s.symbol.numel())
        y = ca.vertcat(*[where[o] for o in self.outputs])
        const_values = [float(c.value) for c in m.constants]
        if const_values:
            sol, y = (ca.substitute(e, const, ca.DM(const_values)) for e in (sol, y))
        self._f = ca.Function(f"{name}_rhs", [t, x, u, pp], [sol[:nxd], y])
        self.parameter_names = [str(s.symbol) for s in m.parameters]
        sizes = {str(s.symbol): int(s.symbol.numel()) for s in m.parameters}
        values = []
        for s in m.parameters:
            key = str(s.symbol)
            v = parameters.pop(key, s.value)
            if isinstance(v, ca.DM):
                v = v.full()
            values.append(np.broadcast_to(np.asarray(v, float).ravel(order="F"), (sizes[key],)))  # CasADi: by column
        if parameters:
            raise InputError(f"{name} has no parameter(s) {sorted(parameters)}; it has {sorted(sizes)}")
        self._p = np.concatenate(values)

    @property
    def function(self) -> ca.Function:
        """The CasADi function ``(t, x, u, p) -> (der(x), y)`` (SX inside; call it with numbers or symbols), the
        parameters ``p`` in :attr:`parameter_names` order."""
        return self._f

    def rhs(self, t, x, u):
        """``(der(x), y)`` at time ``t`` for the state ``x`` and the input vector ``u`` (inputs concatenated
        in :attr:`inputs` order)."""
        xd, y = self._f(t, x, u, self._p)
        return xd.full().ravel(), y.full().ravel()

    def euler(self, t, u, x0):
        """Explicit Euler over the samples ``t`` (N,) with inputs ``u`` (N, nu), held over each step; returns the
        outputs at the samples, ``(N, ny)``, each from the state and inputs of its own sample."""
        t = np.asarray(t, float)
        u = np.asarray(u, float)
        x = np.asarray(x0, float).ravel()
        ys = []
        for k in range(t.size):
            xd, y = self._f(t[k], x, u[k], self._p)
            ys.append(y.full().ravel())
            if k + 1 < t.size:
                x = x + (t[k + 1] - t[k]) * xd.full().ravel()
        return np.array(ys)


def observer_model(params, n: int) -> CompiledModel:
    """The Modelica block of the observer that ``params`` (GM/SOMO/NSOMOParams, ``discretization="euler"``)
    describes, with its gains; :meth:`CompiledModel.euler` then runs the package's discrete observer."""
    if getattr(params, "discretization", "euler") != "euler":
        raise InputError("the Modelica blocks are the continuous observers: only discretization='euler' is theirs")
    if getattr(params, "quadrature", "rectangle") != "rectangle":
        raise InputError("the Modelica blocks are the continuous observers: only quadrature='rectangle' is theirs")
    names = {"GM": ("K",), "SOMO": ("T", "Q"), "NSOMO": ("k", "mu", "alpha", "beta", "k2")}[params.name]
    if params.name == "SOMO" and params.residual != "sigma":
        raise InputError("the Modelica SOMO's tau_ext is sigma (its output u is the full correction)")
    gains = {("beta_" if k == "beta" else k): np.broadcast_to(np.asarray(getattr(params, k), float), (n,))
             for k in names}
    return CompiledModel(params.name, n=n, **gains)


@cache
def correction(name: str) -> ca.Function:
    """The correction of a one-joint observer block as a static function of the momentum error
    ``e = p - p_hat`` (``p_hat = 0``, ``sigma = 0``, the other inputs 0), its gains as arguments, for analyses
    that need the nonlinearity itself (the theorems, describing functions):

    - ``"NSOMO"``: ``(e, k, mu, alpha, beta, k2) -> tau_ext = -nrl(e)`` (eq. 17-18);
    - ``"SOMO"``: ``(e, T, Q) -> (T |e|^(1/2) sgn e, Q sgn e)``: the output ``u`` and ``der(sigma)`` (eq. 15).
    """
    gains = {"NSOMO": ("k", "mu", "alpha", "beta_", "k2"), "SOMO": ("T", "Q")}
    if name not in gains:
        raise InputError(f"correction: {name!r} has no static correction; choose from {sorted(gains)}")
    m = CompiledModel(name, n=1)
    e = ca.SX.sym("e")
    g = {k: ca.SX.sym(k) for k in gains[name]}
    values = {"n": 1, **g}
    xd, y = m.function(0, ca.DM.zeros(len(m.states)), ca.vertcat(0, e, 0, 0),
                       ca.vertcat(*[values[k] for k in m.parameter_names]))
    out = [y[0]] if name == "NSOMO" else [y[m.outputs.index("u")], xd[m.states.index("sigma")]]
    return ca.Function(f"{name}_correction", [e, *g.values()], out)


#: a state that starts at an input at the first evaluation (the observers' p_hat_0 = p_0); others start at 0
X_FROM_INPUT = {"p_hat": "p"}


def fmu_parts(name: str, n: int | None = None) -> dict:
    """What an FMU of ``NsomoCosim.<name>`` needs: the variable layout (inputs, outputs, parameters with their
    defaults, states) and CasADi's C code of the explicit model (``model_gen.c`` / ``.h``)."""
    import tempfile
    from pathlib import Path

    cm = CompiledModel(name, n)
    m = compile_model(name, n)
    f = cm.function
    size = lambda s: int(s.symbol.numel())  # noqa: E731
    parts = {
        "name": name, "n": n,
        "inputs": [(str(s.symbol), size(s)) for s in m.inputs],
        "outputs": [(o, next(size(s) for s in list(m.states) + list(m.alg_states) if str(s.symbol) == o))
                    for o in cm.outputs],
        "parameters": [(str(s.symbol), np.atleast_1d(np.asarray(s.value.full() if isinstance(s.value, ca.DM)
                                                                 else s.value, float)).ravel(order="F").tolist())
                       for s in m.parameters],  # CasADi's order: by column
        "states": [(str(s.symbol), size(s)) for s in m.states],
        "work": {"arg": int(f.sz_arg()), "res": int(f.sz_res()), "iw": int(f.sz_iw()), "w": int(f.sz_w())},
        "function": f.name(),
    }
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("model_gen.c", {"with_header": True, "casadi_real": "double"})
        cg.add(f)
        cg.generate(tmp + "/")
        parts["c"] = (Path(tmp) / "model_gen.c").read_text()
        parts["h"] = (Path(tmp) / "model_gen.h").read_text()
    return parts
