"""An FMU as a co-simulation block, through fmpy (FMI 2.0 co-simulation).

Structured scalar names ``name[i]`` are grouped into vector ports ``name`` of shape
``(n,)``; other scalars are ports of shape ``()``. Parameters are set by name
(scalars, or sequences for vector parameters) before initialisation. With
``batch = B`` the block holds B instances of the FMU and its ports have a leading
batch axis, like the Python blocks.
"""

from __future__ import annotations

import re
import zipfile
from collections import OrderedDict

import numpy as np

from ..block import Block
from ..errors import InputError, InputKeyError, InputTypeError, ToolError

__all__ = ["FMUBlock", "make_callbacks", "FMUError", "read_fmu"]


def read_fmu(path, what: str = "FMU"):
    """fmpy's model description of the FMU at ``path``, validated; one line naming the file when it is no
    regular file, not a zip, a zip without ``modelDescription.xml``, or a description fmpy's schema refuses."""
    from fmpy import read_model_description
    from lxml.etree import LxmlError

    from .._files import check_input_file

    path = check_input_file(path, what)
    try:
        return read_model_description(str(path), validate=True)
    except (zipfile.BadZipFile, KeyError) as exc:  # not a zip, or a zip without modelDescription.xml
        raise InputError(f"{what} {path} is not an FMU ({type(exc).__name__}: {exc})") from None
    except LxmlError as exc:
        raise InputError(f"{what} {path}: modelDescription.xml is not valid XML ({exc})") from None
    except Exception as exc:  # fmpy's schema check raises a bare Exception, its findings on several lines
        if not str(exc).startswith("Failed to validate"):
            raise
        found = "; ".join(line.strip() for line in str(exc).splitlines()[1:3])
        raise InputError(f"{what} {path}: modelDescription.xml is not valid FMI ({found})") from None


class FMUError(ToolError):
    """An FMU call returned fmi2Error; the message carries what the FMU logged."""


def make_callbacks(messages: list):
    """fmi2 callbacks whose logger appends ``(status, category, message)`` to ``messages``."""
    from fmpy import fmi2

    def logger(env, instance, status, category, message):
        messages.append((int(status), (category or b"").decode(errors="replace"),
                         (message or b"").decode(errors="replace")))

    cb = fmi2.fmi2CallbackFunctions()
    cb.logger = fmi2.fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2.defaultCallbacks.allocateMemory
    cb.freeMemory = fmi2.defaultCallbacks.freeMemory
    cb.stepFinished = fmi2.defaultCallbacks.stepFinished
    cb.componentEnvironment = None
    cb._keep = logger  # keep the Python function alive as long as the struct
    return cb

_INDEX = re.compile(r"^(.*)\[(\d+)\]$")


def _group(variables):
    """name -> list of variables ordered by index (scalars: a one-element list with index None)."""
    groups: OrderedDict[str, list] = OrderedDict()
    for v in variables:
        m = _INDEX.match(v.name)
        if m:
            groups.setdefault(m.group(1), []).append((int(m.group(2)), v))
        else:
            groups.setdefault(v.name, []).append((None, v))
    out = OrderedDict()
    for k, lst in groups.items():
        if lst[0][0] is None:
            out[k] = (False, [lst[0][1]])
        else:
            lst.sort(key=lambda x: x[0])
            if [i for i, _ in lst] != list(range(1, len(lst) + 1)):
                raise InputError(f"FMU vector {k} has non-contiguous indices")
            out[k] = (True, [v for _, v in lst])
    return out


class FMUBlock(Block):
    """Wrap an FMU file as a :class:`~nsomo_cosim.block.Block`.

    Parameters
    ----------
    name : str
    path : str or Path
        The ``.fmu`` file.
    parameters : dict, optional
        Parameter values by FMU name (``"gm.K"``, ``"observer"``, ``"tvdt.theta"``...); a
        vector parameter takes a sequence of its length (``tvdt.theta`` of an n-joint
        observer: n x 5).
    feedthrough : bool, optional
        Default: True if any output lists input dependencies in the model description.
    batch : int, optional
        Number of instances run side by side (a leading batch axis on every port).
    """

    def __init__(self, name, path, parameters=None, feedthrough=None, batch=None):
        super().__init__(name)
        from fmpy import extract

        self.path = str(path)
        self.md = read_fmu(self.path)
        if self.md.coSimulation is None:
            raise InputError(f"{self.path} is not a co-simulation FMU")
        self.unzipdir = extract(self.path)
        variables = self.md.modelVariables
        self._in = _group([v for v in variables if v.causality == "input"])
        self._out = _group([v for v in variables if v.causality == "output"])
        self._par = _group([v for v in variables if v.causality == "parameter"])
        self.inputs = tuple(self._in)
        self.outputs = tuple(self._out)
        # an unconnected input keeps the FMU's start value
        self.input_defaults = {k: np.array([float(v.start or 0.0) for v in vs]) if vec else float(vs[0].start or 0.0)
                               for k, (vec, vs) in self._in.items()}
        if feedthrough is None:
            feedthrough = any(u.dependencies for u in self.md.outputs)
        self.feedthrough = bool(feedthrough)
        self.params = dict(parameters or {})
        for k, val in self.params.items():
            if k not in self._par:
                raise InputKeyError(f"FMU {self.md.modelName} has no parameter {k!r}; parameters: {list(self._par)}")
            self._check_parameter(k, val)
        self.batch = batch
        self._slaves = []
        # value-reference arrays per (type, port)
        self._in_vrs = {k: self._vrs(vs) for k, (_, vs) in self._in.items()}
        self._out_vrs = {k: self._vrs(vs) for k, (_, vs) in self._out.items()}
        # one get call per type for all outputs (fmpy's per-call cost dominates a step)
        self._out_by_type = {}
        for k, (typ, vrs) in self._out_vrs.items():
            lst = self._out_by_type.setdefault(typ, ([], []))
            lst[1].append((k, len(lst[0]), len(lst[0]) + len(vrs)))
            lst[0].extend(vrs)

    def _check_parameter(self, k, val):
        """Refuse a value the FMU's variable cannot hold, by name: not a number (or a bool), not finite, or not a
        whole number for an Integer (the FMI call would truncate 1.5 to 1 without a word)."""
        typ = self._vrs(self._par[k][1])[0]
        try:
            v = np.asarray(val, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"FMU block {self.name!r}: parameter {k} must be a number, got {val!r}") from None
        kind = np.asarray(val).dtype.kind
        if kind not in ("iuf" if typ != "Boolean" else "biuf") or not np.all(np.isfinite(v)):
            raise InputError(f"FMU block {self.name!r}: parameter {k} must be finite numbers (not booleans), "
                             f"got {val!r}")
        if typ == "Integer" and not np.all(v == np.round(v)):
            raise InputError(f"FMU block {self.name!r}: parameter {k} is an Integer, got {val!r}")

    @staticmethod
    def _vrs(vs):
        types = {v.type for v in vs}
        if len(types) != 1:
            raise InputError(f"mixed types in one port: {[v.name for v in vs]}")
        return types.pop(), [v.valueReference for v in vs]

    def _set(self, s, typ, vrs, values):
        vals = np.ravel(np.asarray(values, dtype=float))
        if vals.size != len(vrs):
            raise InputError(f"{self.name}: {len(vrs)} values expected, got {vals.size}")
        if typ == "Real":
            s.setReal(vrs, vals.tolist())
        elif typ == "Integer":
            s.setInteger(vrs, [int(x) for x in vals])
        elif typ == "Boolean":
            s.setBoolean(vrs, [bool(x) for x in vals])
        else:
            raise InputTypeError(f"unsupported FMU variable type {typ}")

    def setup(self, t0):
        from fmpy.fmi2 import FMU2Slave

        self.terminate()
        n = 1 if self.batch is None else int(self.batch)
        self.messages = []
        self._guard = self._Guard(self)
        self._io_in = None
        self._callbacks = make_callbacks(self.messages)
        with self._explained("initialisation"):
            for b in range(n):
                s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                              modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=f"{self.name}{b}")
                s.instantiate(callbacks=self._callbacks)
                self._slaves.append(s)
                s.setupExperiment(startTime=t0)
                s.enterInitializationMode()
                for k, val in self.params.items():
                    vec, vs = self._par[k]
                    typ, vrs = self._vrs(vs)
                    v = np.asarray(val, dtype=float)
                    if self.batch is not None and v.ndim >= 1 and v.shape[0] == n and (v.size // n) == len(vrs):
                        v = v[b]
                    self._set(s, typ, vrs, np.broadcast_to(v, (len(vrs),)) if v.size == 1 else v)
                s.exitInitializationMode()
        self._scalar_out = {k: not vec for k, (vec, _) in self._out.items()}
        self._prepare_io()
        self._io_in = None
        self._sent = None  # what evaluate last sent (a feedthrough block's do_step resends only changed inputs)
        self._read_outputs()

    def _explained(self, what):
        """Turn fmpy's FMICallException into an FMUError carrying the FMU's own log message."""
        self._what = what
        return self._guard

    class _Guard:
        def __init__(self, block):
            self.block = block

        def __enter__(self):
            return self

        def __exit__(self, typ, exc, tb):
            from fmpy.fmi1 import FMICallException

            if typ is not None and issubclass(typ, FMICallException):
                b = self.block
                what = b._what if isinstance(b._what, str) else f"{b._what[0]} at t = {b._what[1]:.6g} s"
                logged = "; ".join(m for st, _, m in b.messages[-3:] if st >= 3) or "no message logged"
                raise FMUError(f"FMU block {b.name!r} ({b.md.modelName}) failed in {what}: {exc}: {logged}") from exc
            return False

    def _prepare_io(self):
        """Preallocated ctypes arrays for the per-step calls (fmpy's list conversions cost more than the FMU)."""
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

        ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}
        self._io_out = {}
        for typ, (vrs, _) in self._out_by_type.items():
            cvr = (fmi2ValueReference * len(vrs))(*vrs)
            bufs = [(ctype[typ] * len(vrs))() for _ in self._slaves]
            fn = {"Real": "fmi2GetReal", "Integer": "fmi2GetInteger", "Boolean": "fmi2GetBoolean"}[typ]
            views = [np.ctypeslib.as_array(b) for b in bufs]
            # per port: a scalar output is its one column, a vector one its slice (made once, not per step)
            ports = [(k, a if self._scalar_out[k] else slice(a, b)) for k, a, b in self._out_by_type[typ][1]]
            self._io_out[typ] = (cvr, bufs, fn, views, [s._functions[fn] for s in self._slaves], ports)

    def c_function(self, fn: str, instance: int = 0):
        """``(function, component)``: the FMU's C function ``fn`` as this block calls it on its hot path (fmpy's
        ctypes function, no Python wrapper) and the component of batch member ``instance`` (after ``setup``),
        for measuring that floor: ``function(component, *args)``."""
        s = self._slaves[instance]
        return s._functions[fn], s.component

    @staticmethod
    def _raw(s, fn, *args):
        """Call the FMU's C function directly (fmpy's ctypes function, without its Python wrapper) and check
        the status as fmpy does: above fmi2Warning raises FMICallException."""
        res = s._functions[fn](*args)
        if res > 1:
            from fmpy.fmi1 import FMICallException

            raise FMICallException(function=fn, status=res)

    def _read_outputs(self):
        y = self.y
        for cvr, bufs, fn, views, fns, ports in self._io_out.values():
            nv = len(cvr)
            vals = []
            for s, f, buf, view in zip(self._slaves, fns, bufs, views, strict=True):
                if f(s.component, cvr, nv, buf) > 1:
                    self._raw(s, fn, s.component, cvr, nv, buf)  # raises with the status
                vals.append(view.astype(float))  # a fresh array each step (the recorder keeps them)
            allv = vals[0] if self.batch is None else np.stack(vals)
            for k, sel in ports:
                y[k] = allv[..., sel]

    def _write_inputs(self):
        """All Real inputs in one fmi2SetReal per instance, written straight into a preallocated buffer."""
        if self._io_in is None:
            from fmpy.fmi2 import fmi2Real, fmi2ValueReference

            layout, vrs = [], []
            for k, (typ, kvrs) in self._in_vrs.items():
                if typ != "Real":
                    raise InputTypeError(f"{self.name}: input {k} is {typ}; only Real inputs are supported")
                layout.append((k, len(vrs), len(vrs) + len(kvrs)))
                vrs.extend(kvrs)
            bufs = [(fmi2Real * len(vrs))() for _ in self._slaves]
            views = [np.ctypeslib.as_array(b) for b in bufs]
            slots = [(k, views[0][a:b]) for k, a, b in layout]  # one instance: each port's slice, made once
            self._io_in = (layout, (fmi2ValueReference * len(vrs))(*vrs), bufs, views, len(vrs), slots)
        layout, cvr, bufs, views, nv, slots = self._io_in
        if nv == 0:
            return
        u_all = self.u
        if self.batch is None:
            for k, slot in slots:
                if k in u_all:
                    try:
                        slot[...] = u_all[k]
                    except (ValueError, TypeError):
                        raise InputError(f"FMU block {self.name!r}: input {k} must have {slot.size} value(s), got "
                                         f"shape {np.shape(u_all[k])}") from None
        else:
            for k, a, b in layout:
                if k in u_all:
                    u = np.broadcast_to(np.asarray(u_all[k], float), (len(self._slaves), b - a))
                    for v, ub in zip(views, u, strict=True):
                        v[a:b] = ub
        for s, buf in zip(self._slaves, bufs, strict=True):
            self._raw(s, "fmi2SetReal", s.component, cvr, nv, buf)

    def evaluate(self, t):
        if self.feedthrough:
            with self._explained(("evaluate", t)):  # formatted only if a call fails
                self._write_inputs()
                self._read_outputs()
                u = self.u
                self._sent = [u.get(k) for k in self._in_vrs]

    def do_step(self, t, h):
        with self._explained(("doStep", t)):
            # a feedthrough FMU got its inputs at evaluate: send again only if the master changed them since
            u, sent = self.u, getattr(self, "_sent", None)
            if not self.feedthrough or sent is None or any(
                    u.get(k) is not v for k, v in zip(self._in_vrs, sent, strict=True)):
                self._write_inputs()
            for s in self._slaves:
                self._raw(s, "fmi2DoStep", s.component, t, h, 1)
            if not self.feedthrough:  # a feedthrough block's outputs are read at the next evaluate
                self._read_outputs()

    def terminate(self):
        for s in self._slaves:
            try:
                s.terminate()
            except Exception:  # noqa: BLE001 - an instance in its error state may refuse; free it anyway
                pass
            s.freeInstance()
        self._slaves = []
