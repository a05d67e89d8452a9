"""A URDF of the Panda arm with the identified dynamic parameters of Gaz et al. (2019).

The parameter file (packaged: ``nsomo_cosim/data/panda_gaz2019/parameters.json``) gives the modified-DH
(Craig) kinematics, link masses, centres of mass and inertias about the centre of mass in
the link frames, and the sigmoid friction model. Frame i of the DH table is the URDF frame
of link i (as in franka_description), so joint i's origin is
``RotX(alpha_i) TransX(a_i) TransZ(d_i)``: ``xyz = (a, -d sin(alpha), d cos(alpha))``,
``rpy = (alpha, 0, 0)``; the joint turns about its z axis. Row 8 is the fixed flange.

Collision geometry: pybullet_data's ``franka_panda`` meshes, which are drawn in the same
link frames (their placeholder inertias, 0.1 kg·m² on every axis, are not used).
Joint limits, velocity and effort limits: Franka's datasheet values.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nsomo_cosim.errors import InputError

__all__ = ["PandaParameters", "load_parameters", "panda_urdf", "write_urdf", "JOINT_LIMITS", "collision_mesh"]

#: (lower, upper) rad, velocity rad/s, effort N·m (Franka Emika datasheet)
JOINT_LIMITS = [(-2.8973, 2.8973, 2.175, 87.0), (-1.7628, 1.7628, 2.175, 87.0), (-2.8973, 2.8973, 2.175, 87.0),
                (-3.0718, -0.0698, 2.175, 87.0), (-2.8973, 2.8973, 2.61, 12.0), (-0.0175, 3.7525, 2.61, 12.0),
                (-2.8973, 2.8973, 2.61, 12.0)]


@dataclass(frozen=True)
class PandaParameters:
    """Identified Panda parameters (SI units), validated."""

    a: np.ndarray  # (8,)
    d: np.ndarray  # (8,)
    alpha: np.ndarray  # (8,)
    mass: np.ndarray  # (7,) kg
    com: np.ndarray  # (7, 3) m, in the link frame
    inertia: np.ndarray  # (7, 6) Ixx Ixy Ixz Iyy Iyz Izz about the COM, kg m^2
    phi1: np.ndarray  # (7,) friction model, N·m
    phi2: np.ndarray  # (7,) s/rad
    phi3: np.ndarray  # (7,) rad/s
    source: str = ""

    def __post_init__(self):
        shapes = {"a": (8,), "d": (8,), "alpha": (8,), "mass": (7,), "com": (7, 3), "inertia": (7, 6),
                  "phi1": (7,), "phi2": (7,), "phi3": (7,)}
        for k, shp in shapes.items():
            v = np.asarray(getattr(self, k), float)
            if v.shape != shp:
                raise InputError(f"Panda parameter {k} must have shape {shp}, got {v.shape}")
            if not np.all(np.isfinite(v)):
                raise InputError(f"Panda parameter {k} contains NaN or inf")
            object.__setattr__(self, k, v)
        if np.any(self.mass <= 0):
            raise InputError(f"link masses must be > 0, got {self.mass}")
        for i, I in enumerate(self.inertia):
            M = np.array([[I[0], I[1], I[2]], [I[1], I[3], I[4]], [I[2], I[4], I[5]]])
            if np.min(np.linalg.eigvalsh(M)) <= 0:
                raise InputError(f"inertia of link {i + 1} is not positive definite")

    def scaled(self, mass_scale=1.0, inertia_scale=1.0, com_shift=0.0) -> PandaParameters:
        """A perturbed copy (model error): masses and inertias scaled (scalars or (7,)),
        centres of mass shifted by ``com_shift`` (m, scalar added to every coordinate, or (7, 3))."""
        ms = np.broadcast_to(np.asarray(mass_scale, float), (7,))
        Is = np.broadcast_to(np.asarray(inertia_scale, float), (7,))
        if np.any(ms <= 0) or np.any(Is <= 0):
            raise InputError("mass and inertia scales must be > 0")
        return PandaParameters(self.a, self.d, self.alpha, self.mass * ms, self.com + com_shift,
                               self.inertia * Is[:, None], self.phi1, self.phi2, self.phi3, self.source)


def load_parameters(path) -> PandaParameters:
    """Read ``parameters.json``; a missing or malformed file is a clear error."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"Panda parameter file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"malformed Panda parameter file {path}: {exc}") from exc
    try:
        k, L, f = d["kinematics"], d["links"], d["friction"]
        return PandaParameters(k["a"], k["d"], k["alpha"], L["mass_kg"], L["com_m_in_link_frame"],
                               L["inertia_about_com_kgm2"], f["phi1"], f["phi2"], f["phi3"], d.get("source", ""))
    except KeyError as exc:
        raise InputError(f"Panda parameter file {path} lacks the key {exc}") from None


def _mesh_dir():
    try:
        import pybullet_data
    except ImportError:
        return None
    d = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "collision"
    return d if d.is_dir() else None


def collision_mesh(link: int):
    """The collision mesh that :func:`panda_urdf` attaches to link ``link`` (0 = base), in the frame of
    joint ``link`` (m): ``(vertices (V, 3), triangles (F, 3) vertex indices, outward unit normals (F, 3))``.
    The normals are the triangles' own, oriented like the file's vertex normals."""
    meshes = _mesh_dir()
    if meshes is None:
        raise FileNotFoundError("pybullet_data's franka_panda collision meshes are not installed")
    path = meshes / f"link{int(link)}.obj"
    if not path.is_file():
        raise FileNotFoundError(f"no collision mesh for Panda link {link}: {path}")
    v, vn, tri, tri_n = [], [], [], []
    for ln in path.read_text().splitlines():
        tok = ln.split()
        if not tok:
            continue
        if tok[0] == "v":
            v.append(tok[1:4])
        elif tok[0] == "vn":
            vn.append(tok[1:4])
        elif tok[0] == "f":
            if len(tok) != 4:
                raise InputError(f"{path}: only triangles are supported, got {ln!r}")
            ids = [t.split("/") for t in tok[1:]]
            tri.append([int(i[0]) - 1 for i in ids])
            tri_n.append([int(i[2]) - 1 if len(i) > 2 and i[2] else -1 for i in ids])
    if not v or not tri:
        raise InputError(f"{path} has no vertices or no triangles")
    V, T = np.array(v, float), np.array(tri, int)
    n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    if vn:
        VN, TN = np.array(vn, float), np.array(tri_n, int)
        ref = np.where((TN >= 0)[..., None], VN[np.maximum(TN, 0)], 0.0).sum(axis=1)
        n *= np.where(np.einsum("ij,ij->i", n, ref) < 0, -1.0, 1.0)[:, None]
    return V, T, n


def _f(x) -> str:
    return repr(float(x))


def panda_urdf(P: PandaParameters, collision: str = "mesh", name: str = "panda_gaz2019",
               payload: tuple | None = None) -> str:
    """The URDF text.

    Parameters
    ----------
    collision : "mesh" (pybullet_data's Panda collision meshes), "capsule" (simple shapes) or "none".
    payload : (mass kg, (x, y, z) m in the flange frame), optional, a point mass added on the flange.
    """
    meshes = _mesh_dir() if collision == "mesh" else None
    if collision == "mesh" and meshes is None:
        collision = "capsule"
    # links without an inertial get mass 1 kg in PyBullet: give the base and the flange a negligible one
    tiny = ["    <inertial>", '      <origin xyz="0 0 0" rpy="0 0 0"/>', '      <mass value="1e-6"/>',
            '      <inertia ixx="1e-12" ixy="0" ixz="0" iyy="1e-12" iyz="0" izz="1e-12"/>', "    </inertial>"]
    out = ['<?xml version="1.0"?>', f'<robot name="{name}">', '  <link name="panda_link0">'] + tiny
    out += _collision(0, collision, meshes)
    out += ["  </link>"]
    for i in range(7):
        I = P.inertia[i]
        out += [f'  <link name="panda_link{i + 1}">', "    <inertial>",
                f'      <origin xyz="{_f(P.com[i][0])} {_f(P.com[i][1])} {_f(P.com[i][2])}" rpy="0 0 0"/>',
                f'      <mass value="{_f(P.mass[i])}"/>',
                f'      <inertia ixx="{_f(I[0])}" ixy="{_f(I[1])}" ixz="{_f(I[2])}" iyy="{_f(I[3])}" iyz="{_f(I[4])}" '
                f'izz="{_f(I[5])}"/>', "    </inertial>"]
        out += _collision(i + 1, collision, meshes)
        out += ["  </link>"]
        a, d, al = P.a[i], P.d[i], P.alpha[i]
        lo, hi, vel, eff = JOINT_LIMITS[i]
        out += [f'  <joint name="panda_joint{i + 1}" type="revolute">', f'    <parent link="panda_link{i}"/>',
                f'    <child link="panda_link{i + 1}"/>',
                f'    <origin xyz="{_f(a)} {_f(-d * math.sin(al))} {_f(d * math.cos(al))}" rpy="{_f(al)} 0 0"/>',
                '    <axis xyz="0 0 1"/>',
                f'    <limit lower="{lo}" upper="{hi}" velocity="{vel}" effort="{eff}"/>',
                '    <dynamics damping="0" friction="0"/>', "  </joint>"]
    a, d, al = P.a[7], P.d[7], P.alpha[7]
    out += ['  <link name="panda_flange">']
    if payload is None:
        out += tiny
    else:
        m, (x, y, z) = payload
        if not m > 0:
            raise InputError(f"payload mass must be > 0, got {m}")
        out += ["    <inertial>", f'      <origin xyz="{_f(x)} {_f(y)} {_f(z)}" rpy="0 0 0"/>',
                f'      <mass value="{_f(m)}"/>',
                '      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>', "    </inertial>"]
    out += ["  </link>", '  <joint name="panda_flange_joint" type="fixed">', '    <parent link="panda_link7"/>',
            '    <child link="panda_flange"/>',
            f'    <origin xyz="{_f(a)} {_f(-d * math.sin(al))} {_f(d * math.cos(al))}" rpy="{_f(al)} 0 0"/>',
            "  </joint>",
            "</robot>", ""]
    return "\n".join(out)


_CAPSULES = {0: (0.06, 0.14, 0.07), 1: (0.06, 0.2, -0.1), 2: (0.06, 0.12, 0.0), 3: (0.06, 0.2, -0.1),
             4: (0.06, 0.12, 0.0), 5: (0.06, 0.25, -0.12), 6: (0.05, 0.08, 0.0), 7: (0.05, 0.1, 0.05)}


def _collision(i, kind, meshes):
    if kind == "none":
        return []
    if kind == "mesh":
        return ["    <collision>", '      <origin xyz="0 0 0" rpy="0 0 0"/>',
                f'      <geometry><mesh filename="{meshes / f"link{i}.obj"}"/></geometry>', "    </collision>"]
    r, L, z = _CAPSULES[i]
    return ["    <collision>", f'      <origin xyz="0 0 {z}" rpy="0 0 0"/>',
            f'      <geometry><cylinder radius="{r}" length="{L}"/></geometry>', "    </collision>"]


def write_urdf(path, P: PandaParameters, **kw) -> Path:
    """Write :func:`panda_urdf` to ``path`` atomically (a temporary file, then a rename), so that two
    runs sharing a folder never read a half-written URDF."""
    import os
    import tempfile

    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(panda_urdf(P, **kw))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
