"""The observer's model terms of a URDF robot for a whole log in one compiled call.

``p = M(q) dq`` and ``beta = g(q) - C(q, dq)^T dq`` over N samples: adam-robotics builds ``M``, ``g`` and
``C dq`` from the URDF as CasADi symbols (fixed base: the joint block of its floating-base terms), and
``C^T dq = dM/dt dq - C dq`` (from ``dM/dt = C + C^T``, which Pinocchio's Coriolis matrix satisfies too) with
``dM/dt dq`` by forward differentiation of ``M dq`` along ``dq``. CasADi generates C code of the function mapped
over the samples, each block of samples split over the cores by OpenMP (``OMP_NUM_THREADS`` bounds it; one
thread where the compiler has no OpenMP); it is compiled once per URDF, joint order, armature and gravity, and
cached beside the FMUs.
:meth:`nsomo_cosim.robot_model.URDFModel.terms` uses it with ``backend="c"`` (equal to the Pinocchio path to
1e-10, ``tests/test_compiled_terms.py``).

:func:`compiled_gravity` generates ``g(q)`` alone for one sample, for a compiled control loop to call through a
function pointer (a controller inside a compiled plant loop).
"""

from __future__ import annotations

import ctypes
import hashlib
import subprocess
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

from ._files import install_atomically
from ._stderr import captured_stderr
from .errors import ToolError

__all__ = ["compiled_terms", "compiled_terms_one", "compiled_gravity", "BLOCK"]

#: samples per call of the compiled, mapped function (a longer log is cut into blocks)
BLOCK = 4096


def _library(stem: str, key_parts: list, make):
    """The shared library of the CasADi function ``make(ca, kd, n)`` (a ``ca.Function`` of the URDF's dynamics,
    ``kd`` adam's KinDynComputations), generated as C, compiled with OpenMP where the compiler has it and cached
    beside the FMUs under ``stem`` and the hash of ``key_parts`` (urdf, joint names, ...) and of this file."""
    import casadi as ca

    from .cbuild import cache_dir, compiler, shared_suffix

    urdf, joint_names, gravity = key_parts[0], key_parts[1], key_parts[-1]
    key = hashlib.sha256("|".join([Path(urdf).read_text(), *(repr(k) for k in key_parts[1:])]).encode())
    key.update(Path(__file__).read_bytes())  # a change of the expressions here builds anew
    ext = shared_suffix()
    path = cache_dir() / f"{stem}_{len(joint_names)}_{key.hexdigest()[:16]}{ext}"
    if not path.exists():
        try:
            from adam.casadi import KinDynComputations
        except ImportError as exc:  # pragma: no cover - a dependency
            raise ImportError("compiled model terms need adam-robotics: pip install 'adam-robotics[casadi]'") from exc
        kd = KinDynComputations.from_urdf(urdf, list(joint_names), gravity=np.array([0, 0, -gravity, 0, 0, 0.0]))
        fm = make(ca, kd, len(joint_names))
        with tempfile.TemporaryDirectory(prefix=f"{stem}-") as tmp:
            cg = ca.CodeGenerator("terms.c")
            cg.add(fm)
            cg.generate(tmp + "/")
            part = Path(tmp) / f"lib{ext}"
            cmd = [compiler(), "-O2", "-shared", "-fPIC", str(Path(tmp) / "terms.c"), "-o", str(part), "-lm"]
            r = subprocess.run(cmd[:2] + ["-fopenmp"] + cmd[2:], capture_output=True, text=True)
            if r.returncode != 0:  # a compiler without OpenMP: the same code, one thread (the pragmas are ignored)
                r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                raise ToolError(f"compiling the model terms failed:\n{r.stderr.strip()}")
            install_atomically(path, part)  # a concurrent first use sees a whole library or none
    return path


def _rigid_body(ca, kd, n):
    """adam's fixed-base M(q) (without armature), g(q) and C(q, dq) dq as CasADi symbols of ``q``, ``dq``."""
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    Hb, vb = ca.SX.eye(4), ca.SX.zeros(6)
    return (q, dq, kd.mass_matrix(Hb, q)[6:, 6:], kd.gravity_term(Hb, q)[6:],
            kd.coriolis_term(Hb, q, vb, dq)[6:])


def _work_sizes(lib, name):
    sizes = [ctypes.c_longlong() for _ in range(4)]
    getattr(lib, name + "_work")(*(ctypes.byref(x) for x in sizes))
    return tuple(max(1, int(x.value)) for x in sizes)  # sz_arg, sz_res, sz_iw, sz_w


@cache
def compiled_gravity(urdf: str, joint_names: tuple, gravity: float):
    """``g(q)`` of the URDF (N·m) as generated C for one sample, for a compiled loop to call (a controller's
    gravity compensation): ``(library, address, sizes)``, the CasADi calling convention
    ``int f(const double **arg, double **res, long long *iw, double *w, int mem)`` at ``address`` and its work
    sizes ``(sz_arg, sz_res, sz_iw, sz_w)``; keep ``library`` referenced while the address is used."""
    name = "nsomo_gravity"

    def make(ca, kd, n):
        q, _, _, g, _ = _rigid_body(ca, kd, n)
        return ca.Function(name, [q], [g], {"cse": True})

    lib = ctypes.CDLL(str(_library("nsomo_gravity", [urdf, joint_names, gravity], make)))
    fn = getattr(lib, name)
    return lib, ctypes.cast(fn, ctypes.c_void_p).value, _work_sizes(lib, name)


def _terms_expressions(ca, kd, n, armature):
    """``(q, dq, p, beta)``: ``p = M dq``, ``beta = g - C^T dq`` with ``C^T dq = dM/dt dq - C dq``."""
    q, dq, M, g, c = _rigid_body(ca, kd, n)
    M = M + ca.diag(ca.DM(armature))
    p = M @ dq
    return q, dq, p, g - (ca.jtimes(p, q, dq) - c)


@cache
def compiled_terms_one(urdf: str, joint_names: tuple, armature: tuple, gravity: float):
    """``(p, beta)`` of one sample ``(q, dq)`` as generated C, for a compiled loop to call: ``(library, address,
    sizes)`` as :func:`compiled_gravity` gives them; the same expressions as :func:`compiled_terms`."""
    name = "nsomo_terms_one"

    def make(ca, kd, n):
        q, dq, p, beta = _terms_expressions(ca, kd, n, armature)
        return ca.Function(name, [q, dq], [p, beta], {"cse": True})

    lib = ctypes.CDLL(str(_library("nsomo_terms_one", [urdf, joint_names, armature, gravity], make)))
    return lib, ctypes.cast(getattr(lib, name), ctypes.c_void_p).value, _work_sizes(lib, name)


@cache
def compiled_terms(urdf: str, joint_names: tuple, armature: tuple, gravity: float):
    """A function ``(q, dq) -> (p, beta)`` on ``(N, n)`` arrays for the URDF (compiled on first use, cached)."""
    import casadi as ca

    name = "nsomo_terms_map"

    def make(ca, kd, n):
        q, dq, p, beta = _terms_expressions(ca, kd, n, armature)
        f = ca.Function("nsomo_terms", [q, dq], [p, beta], {"cse": True})
        with captured_stderr():  # casadi's own evaluator has no OpenMP and says so; the generated C has it
            fm = f.map(BLOCK, "openmp")  # the samples of a block split over the cores (OpenMP in the generated C)
            ins = fm.mx_in()
            return ca.Function(name, ins, fm.call(ins))

    path = _library("nsomo_terms", [urdf, joint_names, armature, gravity], make)
    F = ca.external(name, str(path))
    if not all(F.sparsity_in(i).is_dense() and F.sparsity_out(i).is_dense() for i in range(2)):  # pragma: no cover
        return _through_casadi(F)  # a structurally zero term: casadi's own calling convention
    lib = ctypes.CDLL(str(path))
    fn = getattr(lib, name)
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
    n_arg, n_res, n_iw, n_w = _work_sizes(lib, name)

    def terms(q, dq):
        """Each block in place: an (N, n) row-major array is the (n, N) column-major matrix the C code takes,
        so the blocks go in and come out without a copy (only the last, padded block is copied)."""
        N, n = q.shape
        q, dq = np.ascontiguousarray(q, float), np.ascontiguousarray(dq, float)
        P, B = np.empty((N, n)), np.empty((N, n))
        arg, res = (ctypes.c_void_p * n_arg)(), (ctypes.c_void_p * n_res)()
        iw, w = np.zeros(n_iw, np.int64), np.zeros(n_w)
        pad = None
        for i in range(0, N, BLOCK):
            k = min(BLOCK, N - i)
            if k == BLOCK:
                bufs = (q[i:i + k], dq[i:i + k], P[i:i + k], B[i:i + k])
            else:  # the last block, padded (the padding's results are dropped)
                pad = [np.zeros((BLOCK, n)) for _ in range(4)]
                pad[0][:k], pad[1][:k] = q[i:], dq[i:]
                bufs = pad
            arg[0], arg[1] = bufs[0].ctypes.data, bufs[1].ctypes.data
            res[0], res[1] = bufs[2].ctypes.data, bufs[3].ctypes.data
            if fn(arg, res, iw.ctypes.data, w.ctypes.data, 0) != 0:
                raise ToolError(f"the compiled model terms failed on samples {i}..{i + k - 1}")
            if k < BLOCK:
                P[i:], B[i:] = pad[2][:k], pad[3][:k]
        return P, B

    return terms


def _through_casadi(F):  # pragma: no cover - the fallback for sparse terms
    def terms(q, dq):
        N, n = q.shape
        P, B = np.empty((N, n)), np.empty((N, n))
        for i in range(0, N, BLOCK):
            qb, vb_ = q[i:i + BLOCK], dq[i:i + BLOCK]
            k = qb.shape[0]
            if k < BLOCK:  # pad the last block (the padding's results are dropped)
                qb = np.vstack([qb, np.zeros((BLOCK - k, n))])
                vb_ = np.vstack([vb_, np.zeros((BLOCK - k, n))])
            p, b = F(qb.T, vb_.T)
            P[i:i + k], B[i:i + k] = p.full().T[:k], b.full().T[:k]
        return P, B

    return terms
