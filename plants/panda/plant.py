"""The Panda as a PyBullet plant block (pure torque control at 1 kHz), with ground-truth
external joint torques from every contact and every applied force.

PyBullet pitfalls handled (each breaks the momentum identity or the ground truth):

* ``useFixedBase=True`` and ``URDF_USE_INERTIA_FROM_FILE`` (else PyBullet recomputes inertias
  from the collision shapes); gravity and the 1 ms step set explicitly;
* the default velocity motors are disabled (``VELOCITY_CONTROL`` with zero force) before
  ``TORQUE_CONTROL``; the default link damping (0.04) is zeroed with ``changeDynamics``;
* torques are cleared after every ``stepSimulation`` and ``getJointState`` reports 0 applied
  torque in torque control, so the block logs the command it applied;
* the ground truth ``tau_ext = Σ J_c^T F_c`` uses Jacobians from Pinocchio on the same URDF, at
  the world contact points (``positionOnA``), so it does not depend on PyBullet's convention for
  ``calculateJacobian``'s local position (URDF frame) or ``applyExternalForce``'s LINK_FRAME
  position (centre of mass); applied forces are given in the world frame;
* link states are read with ``computeForwardKinematics=True`` (else one step stale);
* spinning and rolling friction are set to zero on the contact objects (``getContactPoints``
  does not report them).

PyBullet steps by semi-implicit Euler, so ``M(q_k)(v_{k+1} - v_k) = h (tau - C v - g + tau_ext)``:
the one-step momentum identity ``p_{k+1} - p_k = h (tau_k - beta_k + tau_ext,k)`` holds to O(h²).
Joint friction (the identified sigmoid plus viscous damping) acts between the torque sensor and
the link: the link receives ``tau_cmd - tau_f(dq)``, the sensor reads ``tau_cmd``.
"""

from __future__ import annotations

import math
from time import perf_counter

import numpy as np

from nsomo_cosim.block import Block
from nsomo_cosim.errors import InputError

__all__ = ["PandaPlant", "ContactObject", "panda_plant_arguments"]


def panda_plant_arguments(q0, viscous, objects):
    """The arguments every Panda plant block checks the same way (this one and
    :class:`nsomo_cosim.plants.panda.mujoco_plant.MujocoPandaPlant`): ``(q0 (7,), viscous (7,), objects list)``."""
    q0 = np.asarray(q0, float)
    if q0.shape != (7,):
        raise InputError(f"q0 must have 7 entries, got {q0.shape}")
    return q0, np.broadcast_to(np.asarray(viscous, float), (7,)), list(objects)


class ContactObject:
    """A body that touches the robot: a sphere or box moved by a position constraint (a hand or a
    hand-held cushion), compliant through PyBullet's contact stiffness and damping.

    Parameters
    ----------
    shape : "sphere" (radius) or "box" (half extents).
    path : callable t -> (x, y, z) world position of the object's centre (m).
    stiffness, damping : contact stiffness (N/m) and damping (N·s/m).
    mass : kg; max_force : N, the holding constraint's strength.
    """

    def __init__(self, name, shape="sphere", size=0.06, path=None, stiffness=3000.0, damping=60.0, mass=1.0,
                 max_force=500.0, lateral_friction=0.5):
        if shape not in ("sphere", "box"):
            raise InputError(f"contact object shape must be 'sphere' or 'box', got {shape!r}")
        if not (stiffness > 0 and damping >= 0 and mass > 0 and max_force > 0):
            raise InputError("contact object needs stiffness > 0, damping >= 0, mass > 0, max_force > 0")
        self.name, self.shape, self.size, self.path = name, shape, size, path
        self.stiffness, self.damping, self.mass, self.max_force = stiffness, damping, mass, max_force
        self.lateral_friction = lateral_friction

    def _at(self, t):
        pos = self.path(t)
        try:
            ok = len(pos) == 3 and all(math.isfinite(float(x)) for x in pos)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"contact object {self.name!r}: its path must give 3 finite coordinates (m), got "
                             f"{pos!r} at t = {t:g} s")
        return pos

    def create(self, pb, cid, t0):
        if self.shape == "sphere":
            col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=self.size, physicsClientId=cid)
        else:
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=self.size, physicsClientId=cid)
        pos = self._at(t0)
        self.body = pb.createMultiBody(self.mass, col, basePosition=pos, physicsClientId=cid)
        pb.changeDynamics(self.body, -1, contactStiffness=self.stiffness, contactDamping=self.damping,
                          lateralFriction=self.lateral_friction, spinningFriction=0.0, rollingFriction=0.0,
                          linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        self.cons = pb.createConstraint(self.body, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos,
                                        physicsClientId=cid)
        pb.changeConstraint(self.cons, pos, maxForce=self.max_force, physicsClientId=cid)
        self._pos = pos
        return self.body

    def move(self, pb, cid, t):
        pos = self.path(t)
        if pos != self._pos:  # a constraint re-set to the same pivot changes nothing; skip the call
            pos = self._at(t)  # checked only when it moves
            pb.changeConstraint(self.cons, pos, maxForce=self.max_force, physicsClientId=cid)
            self._pos = pos


class PandaPlant(Block):
    """PyBullet Panda (7 DOF, fixed base, no fingers), pure torque control.

    Inputs
        ``tau`` (N·m): the commanded joint torque, held over the step.
        ``f_ext`` (N, world frame, default 0): a force applied at ``f_ext_point`` on the last link
        (e.g. a spring-hung bottle), shape (3,).
    Outputs
        ``q``, ``dq``; ``tau_meas`` = the command (what the joint torque sensors read);
        ``tau_link`` = command minus joint friction (what reaches the links);
        ``tau_ext`` = ground truth ``Σ J^T F`` over contacts and applied forces during the step that
        ended at t (N·m); ``f_contact`` = total contact force magnitude on the robot (N);
        ``contact_link`` = the highest robot link touched during the step (1..7; 0 = none; the flange
        counts as link 7); ``flange_pos``, ``flange_vel`` (m, m/s, world).

    Parameters
    ----------
    urdf : path of the plant's URDF (the "true" robot).
    friction : callable dq -> tau_f (N·m), optional; ``viscous`` (N·m·s/rad) added.
    objects : list of :class:`ContactObject`.
    q0 : initial configuration (rad).
    """

    inputs = ("tau", "f_ext")
    outputs = ("q", "dq", "tau_meas", "tau_link", "tau_ext", "f_contact", "contact_link", "flange_pos", "flange_vel")
    input_defaults = {"f_ext": np.zeros(3)}

    def __init__(self, name, urdf, q0, friction=None, viscous=0.0, objects=(), h=1e-3, solver_iterations=50):
        super().__init__(name)
        import pybullet as pb

        self.pb = pb
        self.urdf = str(urdf)
        self.q0, self.viscous, self.objects = panda_plant_arguments(q0, viscous, objects)
        self.friction = friction
        self.h = h
        self.solver_iterations = solver_iterations
        from nsomo_cosim.robot_model import URDFModel

        self.truth_model = URDFModel(self.urdf)  # for the ground-truth Jacobians
        if self.truth_model.n != 7:
            raise InputError(f"{self.urdf} has {self.truth_model.n} joints, the Panda plant needs 7")
        self.cid = None

    # -- lifetime --------------------------------------------------------------------------------
    def setup(self, t0):
        pb = self.pb
        self.terminate()
        self.cid = cid = pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(self.h, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSolverIterations=self.solver_iterations, physicsClientId=cid)
        self.body = pb.loadURDF(self.urdf, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                physicsClientId=cid)
        nj = pb.getNumJoints(self.body, physicsClientId=cid)
        self.joints = [j for j in range(nj) if pb.getJointInfo(self.body, j, physicsClientId=cid)[2]
                       == pb.JOINT_REVOLUTE]
        if len(self.joints) != 7:
            raise InputError(f"PyBullet found {len(self.joints)} revolute joints in {self.urdf}, expected 7")
        self.flange = nj - 1
        for link in range(-1, nj):
            pb.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              physicsClientId=cid)
        for j, q in zip(self.joints, self.q0, strict=True):
            pb.resetJointState(self.body, j, q, 0.0, physicsClientId=cid)
        pb.setJointMotorControlArray(self.body, self.joints, pb.VELOCITY_CONTROL, forces=[0.0] * 7,
                                     physicsClientId=cid)
        for obj in self.objects:
            obj.create(pb, cid, t0)
        pb.performCollisionDetection(physicsClientId=cid)
        for obj in self.objects:
            if pb.getContactPoints(self.body, obj.body, physicsClientId=cid):
                raise InputError(f"contact object {obj.name!r} touches the robot at the start")
        self.t = t0
        self._tau_ext = np.zeros(7)
        self._f = 0.0
        self._link = 0
        self.physics_s = 0.0  # wall time inside stepSimulation: PyBullet's own cost of this run
        self.steps = 0
        self._read(np.zeros(7), np.zeros(7))

    def terminate(self):
        if self.cid is not None:
            try:
                self.pb.disconnect(physicsClientId=self.cid)
            except self.pb.error:
                pass
            self.cid = None

    # -- stepping --------------------------------------------------------------------------------
    def _read(self, tau_meas, tau_link):
        pb, cid = self.pb, self.cid
        st = pb.getJointStates(self.body, self.joints, physicsClientId=cid)
        self.q = np.array([s[0] for s in st])
        self.dq = np.array([s[1] for s in st])
        ls = pb.getLinkState(self.body, self.flange, computeLinkVelocity=1, computeForwardKinematics=1,
                             physicsClientId=cid)
        # fresh arrays every step (the recorder and other blocks may keep them); self.q, self.dq are read-only here
        self.y.update(q=self.q, dq=self.dq, tau_meas=tau_meas, tau_link=tau_link, tau_ext=self._tau_ext,
                      f_contact=np.array(self._f), contact_link=np.array(float(self._link)),
                      flange_pos=np.array(ls[4]), flange_vel=np.array(ls[6]))

    def evaluate(self, t):
        pass

    def _joint_torques(self, q, link_index, point_world, force):
        """``J^T F`` (N·m, 7) of a world force at a world point attached to PyBullet link ``link_index``
        (Pinocchio, true model; PyBullet link i is moved by joint i, Pinocchio id i + 1)."""
        jid = min(link_index + 1, self.truth_model.model.njoints - 1)
        return self.truth_model.contact_torques(q, jid, np.asarray(point_world)[None], np.asarray(force)[None])[0]

    def do_step(self, t, h):
        if abs(h - self.h) > 1e-9:  # Bullet steps its own fixed h: another communication step would desynchronise
            raise InputError(f"{self.name}: the communication step {h:g} s is not the plant's Bullet step {self.h:g} s")
        pb, cid = self.pb, self.cid
        tau_cmd = np.array(self.u["tau"], float)  # a copy: it is the output tau_meas
        if tau_cmd.shape != (7,) or not np.isfinite(tau_cmd).all():
            raise InputError(f"{self.name}: input tau must be 7 finite torques, got {tau_cmd}")
        fr = self.viscous * self.dq + (self.friction(self.dq) if self.friction is not None else 0.0)
        tau_link = tau_cmd - fr
        for obj in self.objects:
            obj.move(pb, cid, t + h)
        q_before = self.q
        f_ext = np.asarray(self.u["f_ext"], float)
        ext = np.zeros(7)
        if f_ext.any():
            pw = self.y["flange_pos"]  # read with forward kinematics at the end of the last step: the current pose
            pb.applyExternalForce(self.body, self.flange, f_ext.tolist(), pw.tolist(), pb.WORLD_FRAME,
                                  physicsClientId=cid)
            ext += self._joint_torques(q_before, self.flange, pw, f_ext)
        pb.setJointMotorControlArray(self.body, self.joints, pb.TORQUE_CONTROL, forces=tau_link.tolist(),
                                     physicsClientId=cid)
        t0 = perf_counter()
        pb.stepSimulation(physicsClientId=cid)
        self.physics_s += perf_counter() - t0
        self.steps += 1
        # contact forces of this step (PyBullet reports those it applied while stepping)
        ftot = np.zeros(3)
        self._link = 0
        for c in pb.getContactPoints(bodyA=self.body, physicsClientId=cid):
            self._link = max(self._link, min(c[3] + 1, 7))
            link, pos_a, normal_b = c[3], c[5], np.array(c[7])
            F = c[9] * normal_b + c[10] * np.array(c[11]) + c[12] * np.array(c[13])
            ext += self._joint_torques(q_before, link, pos_a, F)
            ftot += F
        self._tau_ext = ext
        self._f = math.sqrt(float(ftot @ ftot))  # np.linalg.norm of a vector, without its overhead
        self.t = t + h
        self._read(tau_cmd, tau_link)
