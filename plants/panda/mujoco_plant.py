"""The Panda as a MuJoCo plant block: the same URDF, ports and ground truth as :class:`.plant.PandaPlant`.

MuJoCo (``mujoco`` on the package index) loads the package's generated URDF as it is (the same links, inertias and
collision meshes). What is set so that it simulates the same arm as the PyBullet plant:

* the step ``h`` and MuJoCo's Euler integrator, which is semi-implicit like Bullet's
  (``M(q_k)(v_{k+1} - v_k) = h (tau - C v - g + tau_ext)``, then ``q_{k+1} = q_k + h v_{k+1}``); no joint
  damping, armature or friction loss (the URDF has none); joint friction acts between the torque sensor and the
  link, as in the PyBullet plant;
* no self-collision (PyBullet's ``loadURDF`` computes none without a flag): robot geoms have ``contype 1``,
  ``conaffinity 0``; contact objects ``contype 0``, ``conaffinity 1``, so objects touch the robot and nothing
  else;
* a :class:`~.plant.ContactObject` is a body of its mass on three slide joints, held on its path by
  servos (:data:`HOLD_W`) limited to its ``max_force`` (PyBullet: a position constraint of that strength), with
  one sphere or box geom; its contact with the robot is MuJoCo's soft contact in direct mode, retuned every step
  so that it acts as a spring-damper of the object's stiffness and damping in N/m and N·s/m (``_retune``;
  :data:`SOLIMP` says what that spring is and is not), with sliding friction only (``condim 3``, elliptic cone;
  PyBullet's spinning and rolling friction are zero too). Where the engines still differ: Bullet's contact stiffness and
  damping act through its own solver (ERP, CFM) and its friction through two directions.

Ground truth, two readings: ``tau_ext = Σ J_c^T F_c`` over the step's contacts, with Pinocchio's Jacobians at the
contact points at the step's start configuration (the PyBullet plant's code path), and MuJoCo's own
``qfrc_constraint`` (the joint-space force of every constraint that acted during the step), output as
``tau_ext_engine``. They agree while no joint limit is active (a test checks it); the one-step momentum identity
``p_{k+1} - p_k = h (tau_k - beta_k + tau_ext,k)`` holds to O(h²), as on Bullet.
"""

from __future__ import annotations

import math
from time import perf_counter

import numpy as np

from nsomo_cosim.block import Block
from nsomo_cosim.errors import InputError

__all__ = ["MujocoPandaPlant", "SOLIMP"]

#: natural frequency (rad/s) of the servos that hold a contact object on its path (stiffness ``mass × HOLD_W²``,
#: critically damped by its slide joints' damping, which MuJoCo's Euler step integrates implicitly; each servo
#: limited to the object's ``max_force``: PyBullet holds it with a position constraint of that strength). 200 rad/s
#: is 0.2 per 1-ms step, well inside the explicit step's range, and sags 0.25 mm under gravity
HOLD_W = 200.0
#: the contacts' impedance (MuJoCo's solimp), constant 0.5. MuJoCo's soft contact is not a spring: with impedance d
#: the contact's acceleration obeys a1 + d (b v + k r) = (1 - d) a0 (a0: without the contact), so a press held
#: still settles at r = (1 - d) / d × F / (m_eff k). With d = 0.5 and k = K / m_eff (``_retune``) that is F / K,
#: the object's own spring; a contact made with no push behind it (a0 = 0) is half as stiff.
SOLIMP = (0.5, 0.5, 0.001, 0.5, 2.0)


class MujocoPandaPlant(Block):
    """MuJoCo Panda (7 DOF, fixed base), pure torque control: the ports and parameters of
    :class:`.plant.PandaPlant`, plus the output ``tau_ext_engine`` (MuJoCo's ``qfrc_constraint``)."""

    inputs = ("tau", "f_ext")
    outputs = ("q", "dq", "tau_meas", "tau_link", "tau_ext", "tau_ext_engine", "f_contact", "contact_link",
               "flange_pos", "flange_vel")
    input_defaults = {"f_ext": np.zeros(3)}

    def __init__(self, name, urdf, q0, friction=None, viscous=0.0, objects=(), h=1e-3):
        super().__init__(name)
        try:
            import mujoco
        except ImportError:
            from nsomo_cosim.errors import ToolError

            raise ToolError("the MuJoCo engine needs the mujoco package: pip install 'nsomo-cosim[mujoco]'") from None

        from .plant import panda_plant_arguments

        self.mj = mujoco
        self.urdf = str(urdf)
        self.q0, self.viscous, self.objects = panda_plant_arguments(q0, viscous, objects)
        self.friction = friction
        if not h > 0:
            raise InputError(f"the MuJoCo step must be > 0 s, got {h}")
        self.h = h
        from nsomo_cosim.robot_model import URDFModel

        self.truth_model = URDFModel(self.urdf)
        if self.truth_model.n != 7:
            raise InputError(f"{self.urdf} has {self.truth_model.n} joints, the Panda plant needs 7")
        self.model = self.data = None

    # -- the model --------------------------------------------------------------------------------
    def _compile(self, t0):
        mj = self.mj
        try:
            spec = mj.MjSpec.from_file(self.urdf)
        except ValueError as exc:  # MuJoCo's parser: a missing mesh, a malformed file
            raise InputError(f"MuJoCo cannot load {self.urdf}: {exc}") from None
        spec.option.timestep = self.h
        spec.option.integrator = mj.mjtIntegrator.mjINT_EULER
        spec.option.gravity = [0.0, 0.0, -9.81]
        spec.option.cone = mj.mjtCone.mjCONE_ELLIPTIC  # a contact's first constraint row is its normal
        for g in spec.geoms:  # the robot: touched by objects, never by itself
            g.contype, g.conaffinity = 1, 0
        flange = spec.body("panda_flange") or spec.body("panda_link7")
        if flange is None:
            raise InputError(f"{self.urdf} has no panda_flange or panda_link7 link")
        flange.add_site(name="flange")  # the flange frame (MuJoCo fuses the fixed flange link into link 7)
        self._start = []
        for obj in self.objects:
            pos = obj._at(t0)
            body = spec.worldbody.add_body(name=f"object:{obj.name}", pos=list(pos))
            for axis, ax in zip("xyz", np.eye(3), strict=True):  # held on its path by force-limited servos
                body.add_joint(name=f"object:{obj.name}:{axis}", type=mj.mjtJoint.mjJNT_SLIDE, axis=list(ax),
                               damping=2.0 * obj.mass * HOLD_W)
            if obj.shape == "sphere":
                size = [float(obj.size), 0.0, 0.0]
                typ = mj.mjtGeom.mjGEOM_SPHERE
            else:
                size = [float(x) for x in np.broadcast_to(np.asarray(obj.size, float), (3,))]
                typ = mj.mjtGeom.mjGEOM_BOX
            body.add_geom(type=typ, size=size, contype=0, conaffinity=1, condim=3,
                          friction=[obj.lateral_friction, 0.0, 0.0],
                          solref=[-obj.stiffness / obj.mass, -obj.damping / obj.mass], solimp=list(SOLIMP),
                          mass=obj.mass)
            kp = obj.mass * HOLD_W ** 2
            for axis in "xyz":
                spec.add_actuator(name=f"object:{obj.name}:{axis}", target=f"object:{obj.name}:{axis}",
                                  trntype=mj.mjtTrn.mjTRN_JOINT, gainprm=[kp] + [0.0] * 9,
                                  biastype=mj.mjtBias.mjBIAS_AFFINE, biasprm=[0.0, -kp, 0.0] + [0.0] * 7,
                                  forcelimited=True, forcerange=[-obj.max_force, obj.max_force])
            self._start.append(np.asarray(pos, float))
        model = spec.compile()
        self._obj_geom = [model.body(f"object:{o.name}").geomadr[0] for o in self.objects]
        names = [model.body(i).name for i in range(model.nbody)]
        # robot body -> the link number the PyBullet plant reports (1..7, the flange counts as 7; 0 the base)
        self._link_of = np.zeros(model.nbody, int)
        for i, nm in enumerate(names):
            if nm.startswith("panda_link") and nm[10:].isdigit():
                self._link_of[i] = int(nm[10:])
            elif nm == "panda_flange":
                self._link_of[i] = 7
        self._robot_body = np.array([not nm.startswith("object:") for nm in names])  # the world holds link 0
        self._site = model.site("flange").id
        self._flange = int(model.site_bodyid[self._site])
        jn = [model.joint(i).name for i in range(model.njnt)]
        robot = [i for i, nm in enumerate(jn) if not nm.startswith("object:")]
        if len(robot) != 7 or [model.jnt_dofadr[i] for i in robot] != list(range(7)) or \
                any(model.jnt_type[i] != mj.mjtJoint.mjJNT_HINGE for i in robot):
            raise InputError(f"MuJoCo found joints {jn} in {self.urdf}, expected 7 revolute ones first")
        return model

    # -- lifetime --------------------------------------------------------------------------------
    def setup(self, t0):
        mj = self.mj
        self.model = self._compile(t0)
        self.data = d = mj.MjData(self.model)
        d.qpos[:7] = self.q0
        d.qvel[:] = 0.0
        mj.mj_forward(self.model, d)
        for c in d.contact[: d.ncon]:
            raise InputError(f"contact object touches the robot at the start (geoms {c.geom1}, {c.geom2})")
        self.t = t0
        self._tau_ext = np.zeros(7)
        self._tau_engine = np.zeros(7)
        self._f = 0.0
        self._link = 0
        self.physics_s = 0.0
        self.steps = 0
        self._jacp = np.zeros((3, self.model.nv))
        self._read(np.zeros(7), np.zeros(7))

    def terminate(self):
        self.model = self.data = None

    # -- stepping --------------------------------------------------------------------------------
    def _read(self, tau_meas, tau_link):
        mj, m, d = self.mj, self.model, self.data
        mj.mj_kinematics(m, d)  # the new pose (mj_step leaves the kinematics of the step's start)
        mj.mj_comPos(m, d)
        mj.mj_jacSite(m, d, self._jacp, None, self._site)
        self.q = d.qpos[:7].copy()
        self.dq = d.qvel[:7].copy()
        self.y.update(q=self.q, dq=self.dq, tau_meas=tau_meas, tau_link=tau_link, tau_ext=self._tau_ext,
                      tau_ext_engine=self._tau_engine, f_contact=np.array(self._f),
                      contact_link=np.array(float(self._link)), flange_pos=d.site_xpos[self._site].copy(),
                      flange_vel=self._jacp[:, :7] @ d.qvel[:7])

    def evaluate(self, t):
        pass

    def _retune(self, seen: dict) -> None:
        """MuJoCo's soft contact makes the contact point's *acceleration* follow ``-k r - b v`` (``solref`` in direct
        mode), so its force is ``m_eff (k r + b v)`` with ``m_eff`` the robot's effective mass along the normal
        there. To give each object its stiffness and damping in N/m and N·s/m, an object's ``k`` and ``b`` are set
        from the inverse effective mass ``n^T J M^-1 J^T n`` at its last contact point (at the step's start
        configuration), for the next step; before its first contact, per kilogram of the object's own mass."""
        mj, m, d = self.mj, self.model, self.data
        if not seen:
            return
        jacp = np.zeros((3, m.nv))
        for gid, obj in zip(self._obj_geom, self.objects, strict=True):
            if gid not in seen:
                continue
            body, pos, normal = seen[gid]
            mj.mj_jac(m, d, jacp, None, pos, body)
            jn = normal @ jacp
            x = np.zeros(m.nv)
            mj.mj_solveM(m, d, x.reshape(1, -1), jn.reshape(1, -1))
            inv_mass = float(jn @ x) + 1.0 / obj.mass  # the robot's side and the object's (a point mass)
            if inv_mass > 0:
                m.geom_solref[gid] = (-obj.stiffness * inv_mass, -obj.damping * inv_mass)

    def do_step(self, t, h):
        if abs(h - self.h) > 1e-9:
            raise InputError(f"{self.name}: the communication step {h:g} s is not the plant's MuJoCo step {self.h:g} s")
        mj, m, d = self.mj, self.model, self.data
        tau_cmd = np.array(self.u["tau"], float)
        if tau_cmd.shape != (7,) or not np.isfinite(tau_cmd).all():
            raise InputError(f"{self.name}: input tau must be 7 finite torques, got {tau_cmd}")
        fr = self.viscous * self.dq + (self.friction(self.dq) if self.friction is not None else 0.0)
        tau_link = tau_cmd - fr
        for i, obj in enumerate(self.objects):  # the servos' set points: the path's displacement from the start
            d.ctrl[3 * i: 3 * i + 3] = np.asarray(obj._at(t + h), float) - self._start[i]
        q_before = self.q
        d.qfrc_applied[:7] = tau_link
        d.xfrc_applied[:] = 0.0
        f_ext = np.asarray(self.u["f_ext"], float)
        ext = np.zeros(7)
        if f_ext.any():  # at the flange frame's origin, as the PyBullet plant applies it
            pw = self.y["flange_pos"]
            d.xfrc_applied[self._flange, :3] = f_ext
            d.xfrc_applied[self._flange, 3:] = np.cross(pw - d.xipos[self._flange], f_ext)
            ext += self.truth_model.contact_torques(q_before, 7, pw[None], f_ext[None])[0]
        t0 = perf_counter()
        mj.mj_step(m, d)
        self.physics_s += perf_counter() - t0
        self.steps += 1
        ftot = np.zeros(3)
        self._link = 0
        f6 = np.zeros(6)
        seen = {}
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            robot = b1 if self._robot_body[b1] else b2
            seen.setdefault(c.geom2 if robot == b1 else c.geom1, (robot, np.array(c.pos), np.array(c.frame[:3])))
            mj.mj_contactForce(m, d, i, f6)
            F = c.frame.reshape(3, 3).T @ f6[:3]  # the contact-frame force in world axes: on geom2, from geom1
            if robot == b1:
                F = -F
            link = int(self._link_of[robot])
            self._link = max(self._link, link)
            if link > 0:
                ext += self.truth_model.contact_torques(q_before, link, np.asarray(c.pos)[None], F[None])[0]
            ftot += F
        self._tau_ext = ext
        self._tau_engine = d.qfrc_constraint[:7].copy()
        self._retune(seen)
        self._f = math.sqrt(float(ftot @ ftot))
        self.t = t + h
        self._read(tau_cmd, tau_link)
