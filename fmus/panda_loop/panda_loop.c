/* The simulated Panda's closed loop in one C loop: the Bullet world of nsomo_cosim.plants.panda.PandaPlant, the
 * PD + gravity controller of nsomo_cosim.blocks.PDGravityController and, optionally, the point mass on an
 * elastic string from the flange of nsomo_cosim.plants.panda.bottle.BottleSpring, stepped together without Python per
 * step. Built as a shared library by nsomo_cosim.plants.panda.loop and called through ctypes (PandaLoop).
 *
 * Bullet is driven through its C client API (bullet3 examples/SharedMemory/PhysicsClientC_API.h and
 * PhysicsDirectC_API.h), whose entry points the pybullet extension module exports: nsomo_panda_bind dlopens
 * that module and resolves them, so no Bullet headers or second copy of Bullet are needed. The calls are
 * those pybullet makes for the Python plant's own calls, in the same order, in a physics server of this
 * library's own (b3ConnectPhysicsDirect): the two loops step the same world.
 *
 * Per communication point t_k (the master's order: evaluate, record, step):
 *   controller   tau_k = g(q_k) + Kp (qd_k - q_k) + Kd (dqd_k - dq_k)     g: CasADi's code for the URDF
 *                (with the reaction, from the detector's first stop on: qd = q at that sample, dqd = 0)
 *   reaction     (react = 1) the sensor on (q_k, dq_k, tau_k) with this run's noise row and quantisation, the
 *                observer's p, beta (CasADi's code), rho, its residual r_k (the FMU's update, through pointers);
 *                after the step: |r_k| > threshold for `debounce` samples in a row flags a joint, which stops
 *                the robot from t_{k+1} (a unit delay, as the Detector block decides); the observer advances
 *   string       F_k   = (k s + c (v_b - v_f).u [s > 0]) u,  u = (x_b - x_f)/|x_b - x_f|, s = max(|.| - L0, 0)
 *   plant        tau_link = tau_k - (viscous dq_k + phi1/(1+exp(-phi2 (dq_k+phi3))) - phi1/(1+exp(-phi2 phi3)))
 *                each contact object's holding constraint moved to its position at t_{k+1} (if it moves)
 *                F_k applied at the flange frame's origin (world frame); tau_ext = J(q_k)^T F_k with the
 *                Jacobian's columns z_i x (p - o_i) from the joint frames' world poses at t_k
 *                torque control with tau_link, one stepSimulation, the robot's contact points read back, each
 *                contact force (normal and both lateral friction forces, at the point on the robot) adding
 *                J_link(q_k)^T F to tau_ext (the columns of the joints that move the touched link), then the
 *                joint states and link states
 *   string       v_b += h (-F_k / m + g_vec), x_b += h v_b   (semi-implicit Euler, as BottleSpring.do_step)
 *
 * Each output row k holds what the Python blocks show at t_k: q, dq, tau_meas, tau_link, tau_ext, f_contact (the
 * magnitude of the summed contact force) and contact_link (the highest link touched, the flange counting as
 * link n; 0 = none) of the step that ended at t_k (zero at the start), flange_pos, flange_vel, the
 * controller's tau and the string's f_ext.
 *
 * Functions return 0 (a handle: non-NULL) or a step number / NULL with a one-line message in err. */
#define _POSIX_C_SOURCE 200809L /* clock_gettime, dlopen under -std=c99 */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define NMAX 16
#define OMAX 8

/* opaque handles and the two structs read back (SharedMemoryPublic.h: b3JointSensorState, b3LinkState) */
typedef struct b3PhysicsClientHandle__ *Client;
typedef struct b3SharedMemoryCommandHandle__ *Cmd;
typedef struct b3SharedMemoryStatusHandle__ *Status;
typedef struct { double position, velocity, reaction[6], motor_torque; } JointState;
typedef struct {
    double com_position[3], com_orientation[4], local_inertial_position[3], local_inertial_orientation[4];
    double frame_position[3], frame_orientation[4]; /* the URDF link frame, world */
    double linear_velocity[3], angular_velocity[3]; /* of the centre of mass, world */
    double aabb_min[3], aabb_max[3];
} LinkState;

typedef struct { /* b3JointInfo: what createConstraint fills in (type, frames, axis), the rest zero */
    char link_name[1024], joint_name[1024];
    int joint_type, q_index, u_index, joint_index, flags;
    double damping, friction, lower_limit, upper_limit, max_force, max_velocity;
    double parent_frame[7], child_frame[7], axis[3];
    int parent_index, q_size, u_size;
} JointInfo;
typedef struct { /* b3ContactPointData */
    int flags, body_a, body_b, link_a, link_b;
    double position_on_a[3], position_on_b[3], normal_on_b[3], distance, normal_force;
    double friction_force1, friction_force2, friction_direction1[3], friction_direction2[3];
} ContactPoint;
typedef struct { int count; ContactPoint *points; } ContactInformation; /* b3ContactInformation */

/* SharedMemoryPublic.h (bullet3 of pybullet 3.2.7): EnumSharedMemoryServerStatus, control modes, flags. In bullet3's
 * history the four structs above are unchanged since 2018 and these status values since 2021-03 (later entries
 * were appended), so every pybullet >= 3.2.5 agrees; a different value fails the command's status check, loudly. */
enum { CLIENT_COMMAND_COMPLETED = 2, URDF_LOADING_COMPLETED = 6, ACTUAL_STATE_UPDATE_COMPLETED = 21,
       STEP_COMPLETED = 26, CONTACT_POINT_INFORMATION_COMPLETED = 39, USER_CONSTRAINT_COMPLETED = 56,
       CREATE_COLLISION_SHAPE_COMPLETED = 80, CREATE_MULTI_BODY_COMPLETED = 84,
       PERFORM_COLLISION_DETECTION_COMPLETED = 112 };
enum { CONTROL_MODE_VELOCITY = 0, CONTROL_MODE_TORQUE = 1, EF_WORLD_FRAME = 2, FIXED_JOINT = 4 };

#define B3_API(X)                                                                      \
    X(Client, b3ConnectPhysicsDirect, (void))                                          \
    X(void, b3DisconnectSharedMemory, (Client))                                        \
    X(int, b3CanSubmitCommand, (Client))                                               \
    X(Status, b3SubmitClientCommandAndWaitStatus, (Client, Cmd))                       \
    X(int, b3GetStatusType, (Status))                                                  \
    X(int, b3GetStatusBodyIndex, (Status))                                             \
    X(Cmd, b3InitPhysicsParamCommand, (Client))                                        \
    X(int, b3PhysicsParamSetGravity, (Cmd, double, double, double))                    \
    X(int, b3PhysicsParamSetTimeStep, (Cmd, double))                                   \
    X(int, b3PhysicsParamSetNumSolverIterations, (Cmd, int))                           \
    X(Cmd, b3LoadUrdfCommandInit, (Client, const char *))                              \
    X(int, b3LoadUrdfCommandSetUseFixedBase, (Cmd, int))                               \
    X(int, b3LoadUrdfCommandSetFlags, (Cmd, int))                                      \
    X(int, b3LoadUrdfCommandSetStartPosition, (Cmd, double, double, double))           \
    X(int, b3LoadUrdfCommandSetStartOrientation, (Cmd, double, double, double, double)) \
    X(int, b3GetNumJoints, (Client, int))                                              \
    X(Cmd, b3InitChangeDynamicsInfo, (Client))                                         \
    X(int, b3ChangeDynamicsInfoSetLinearDamping, (Cmd, int, double))                   \
    X(int, b3ChangeDynamicsInfoSetAngularDamping, (Cmd, int, double))                  \
    X(int, b3ChangeDynamicsInfoSetJointDamping, (Cmd, int, int, double))               \
    X(Cmd, b3CreatePoseCommandInit, (Client, int))                                     \
    X(int, b3CreatePoseCommandSetJointPosition, (Client, Cmd, int, double))            \
    X(int, b3CreatePoseCommandSetJointVelocity, (Client, Cmd, int, double))            \
    X(Cmd, b3JointControlCommandInit2, (Client, int, int))                             \
    X(int, b3JointControlSetDesiredVelocity, (Cmd, int, double))                       \
    X(int, b3JointControlSetKd, (Cmd, int, double))                                    \
    X(int, b3JointControlSetMaximumForce, (Cmd, int, double))                          \
    X(int, b3JointControlSetDesiredForceTorque, (Cmd, int, double))                    \
    X(Cmd, b3ApplyExternalForceCommandInit, (Client))                                  \
    X(void, b3ApplyExternalForce, (Cmd, int, int, const double *, const double *, int)) \
    X(Cmd, b3InitStepSimulationCommand, (Client))                                      \
    X(Cmd, b3RequestActualStateCommandInit, (Client, int))                             \
    X(int, b3RequestActualStateCommandComputeLinkVelocity, (Cmd, int))                 \
    X(int, b3RequestActualStateCommandComputeForwardKinematics, (Cmd, int))            \
    X(int, b3GetJointState, (Client, Status, int, JointState *))                       \
    X(int, b3GetLinkState, (Client, Status, int, LinkState *))                         \
    X(Cmd, b3CreateCollisionShapeCommandInit, (Client))                                \
    X(int, b3CreateCollisionShapeAddSphere, (Cmd, double))                             \
    X(int, b3CreateCollisionShapeAddBox, (Cmd, const double *))                        \
    X(int, b3GetStatusCollisionShapeUniqueId, (Status))                                \
    X(Cmd, b3CreateMultiBodyCommandInit, (Client))                                     \
    X(int, b3CreateMultiBodyBase, (Cmd, double, int, int, const double *, const double *, const double *, \
                                   const double *))                                    \
    X(int, b3ChangeDynamicsInfoSetContactStiffnessAndDamping, (Cmd, int, int, double, double)) \
    X(int, b3ChangeDynamicsInfoSetLateralFriction, (Cmd, int, int, double))            \
    X(int, b3ChangeDynamicsInfoSetSpinningFriction, (Cmd, int, int, double))           \
    X(int, b3ChangeDynamicsInfoSetRollingFriction, (Cmd, int, int, double))            \
    X(Cmd, b3InitCreateUserConstraintCommand, (Client, int, int, int, int, JointInfo *)) \
    X(int, b3GetStatusUserConstraintUniqueId, (Status))                                \
    X(Cmd, b3InitChangeUserConstraintCommand, (Client, int))                           \
    X(int, b3InitChangeUserConstraintSetPivotInB, (Cmd, const double *))               \
    X(int, b3InitChangeUserConstraintSetMaxForce, (Cmd, double))                       \
    X(Cmd, b3InitPerformCollisionDetectionCommand, (Client))                           \
    X(Cmd, b3InitRequestContactPointInformation, (Client))                             \
    X(void, b3SetContactFilterBodyA, (Cmd, int))                                       \
    X(void, b3GetContactPointInformation, (Client, ContactInformation *))

#define DECLARE(ret, name, args) static ret(*name) args;
B3_API(DECLARE)
#undef DECLARE

/* CasADi's generated function of g(q): int f(const double **arg, double **res, long long *iw, double *w, int mem) */
typedef int (*CasadiFn)(const double **, double **, long long *, double *, int);

/* the configuration, as nsomo_cosim.plants.panda.loop.Config lays it out (ctypes.Structure) */
typedef struct {
    int n;                  /* joints (revolute, in chain order) */
    int flange;             /* Bullet link index of the flange (where the string force acts) */
    int joints[NMAX];       /* Bullet joint index of each joint */
    int dofs[NMAX];         /* its velocity (u) index, pybullet's getJointInfo()[4] */
    double axis[NMAX][3];   /* its axis in its child link's URDF frame */
    double q0[NMAX];
    double h;               /* Bullet's fixed step (s) */
    int solver_iterations;
    double gravity;         /* m/s^2, along -z */
    double kp[NMAX], kd[NMAX];
    int sigmoid;            /* 1: the plant's joint friction has the sigmoid term */
    double phi1[NMAX], phi2[NMAX], phi3[NMAX], viscous[NMAX];
    int string;             /* 1: a point mass on an elastic string hangs from the flange */
    double s_mass, s_k, s_c, s_rest, s_pull, s_g;
    CasadiFn g_fn;          /* g(q), CasADi's calling convention */
    long g_sz_arg, g_sz_res, g_sz_iw, g_sz_w;
    int n_objects;          /* contact objects (ContactObject), each held by a fixed constraint */
    int o_shape[OMAX];      /* 0 sphere (o_size[0] the radius), 1 box (o_size the half extents) */
    double o_size[OMAX][3], o_start[OMAX][3];
    double o_mass[OMAX], o_stiffness[OMAX], o_damping[OMAX], o_friction[OMAX], o_max_force[OMAX];
    /* the reaction (react = 1): the detection chain of the stepped loop, per sample, and the controller's hold */
    int react;
    double resolution[3][NMAX]; /* the sensor's quantisation of q, dq, tau (0: none); its noise comes per run */
    CasadiFn terms_fn;          /* (q, dq) -> (p, beta) of the observer's model, CasADi's calling convention */
    long t_sz_arg, t_sz_res, t_sz_iw, t_sz_w;
    int rho_sigmoid;            /* 1: the observer's rho is the sigmoid of the measured velocity (rphi*) */
    double rphi1[NMAX], rphi2[NMAX], rphi3[NMAX];
    void *observer;             /* an observer instance (nsomo_observer_new) and its two functions */
    int (*observer_residual)(void *, const double *, const double *, const double *, const double *, double *);
    int (*observer_advance)(void *, double);
    double threshold[NMAX];     /* the detector: |r| > threshold for `debounce` samples in a row raises a flag */
    int debounce;
} Config;

typedef struct {
    Config c;
    Client sm;
    int body;
    double q[NMAX], dq[NMAX], origin[NMAX][3], z[NMAX][3], fpos[3], fvel[3];
    double tau_meas[NMAX], tau_link[NMAX], tau_ext[NMAX], at_zero[NMAX], r_at_zero[NMAX];
    int s_ready;
    double s_x[3], s_v[3];
    int o_body[OMAX], o_constraint[OMAX];
    double o_pivot[OMAX][3];
    double f_contact, contact_link;
    const double **t_arg; /* the observer's model terms' work */
    double **t_res;
    long long *t_iw;
    double *t_w;
    int count[NMAX], flags[NMAX], stop, holding; /* the detector's state, the controller's latch */
    double hold_q[NMAX], r[NMAX];
    const double **g_arg;
    double **g_res;
    long long *g_iw;
    double *g_w;
    double physics_s;
    long steps;
} Loop;

static void say(char *err, long errlen, const char *fmt, ...) {
    if (!err || errlen <= 0) return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(err, (size_t)errlen, fmt, ap);
    va_end(ap);
}

int nsomo_panda_width(int n) { return 5 * n + 2 + 3 + 3 + n + 3 + 2 + n; }

long nsomo_panda_config_size(void) { return (long)sizeof(Config); }

int nsomo_panda_bind(const char *module_path, char *err, long errlen) {
    void *lib = dlopen(module_path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        say(err, errlen, "cannot open the pybullet module %s: %s", module_path, dlerror());
        return 1;
    }
#define RESOLVE(ret, name, args)                                                                     \
    *(void **)(&name) = dlsym(lib, #name);                                                         \
    if (!name) {                                                                                   \
        say(err, errlen, "the pybullet module %s does not export %s (a pybullet without Bullet's C API)", \
            module_path, #name);                                                                   \
        return 1;                                                                                  \
    }
    B3_API(RESOLVE)
#undef RESOLVE
    return 0;
}

static int submit(Loop *L, Cmd cmd, int expected, const char *what, Status *out, char *err, long errlen) {
    Status s = b3SubmitClientCommandAndWaitStatus(L->sm, cmd);
    int type = b3GetStatusType(s);
    if (expected >= 0 && type != expected) {
        say(err, errlen, "Bullet answered status %d to %s (expected %d)", type, what, expected);
        return 1;
    }
    if (out) *out = s;
    return 0;
}

/* joint states and link states (forward kinematics and link velocities computed) into the loop's state */
static int read_state(Loop *L, char *err, long errlen) {
    Cmd cmd = b3RequestActualStateCommandInit(L->sm, L->body);
    b3RequestActualStateCommandComputeLinkVelocity(cmd, 1);
    b3RequestActualStateCommandComputeForwardKinematics(cmd, 1);
    Status s;
    if (submit(L, cmd, ACTUAL_STATE_UPDATE_COMPLETED, "the state request", &s, err, errlen)) return 1;
    const Config *c = &L->c;
    for (int i = 0; i < c->n; i++) {
        JointState js;
        LinkState ls;
        if (!b3GetJointState(L->sm, s, c->joints[i], &js) || !b3GetLinkState(L->sm, s, c->joints[i], &ls)) {
            say(err, errlen, "Bullet gave no state for joint %d", c->joints[i]);
            return 1;
        }
        L->q[i] = js.position;
        L->dq[i] = js.velocity;
        /* the joint axis in the world: the child frame's rotation (quaternion x, y, z, w) applied to it */
        const double x = ls.frame_orientation[0], y = ls.frame_orientation[1], z = ls.frame_orientation[2],
                     w = ls.frame_orientation[3];
        const double R[3][3] = {{1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)},
                                {2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)},
                                {2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)}};
        for (int r = 0; r < 3; r++) {
            L->origin[i][r] = ls.frame_position[r];
            L->z[i][r] = R[r][0] * c->axis[i][0] + R[r][1] * c->axis[i][1] + R[r][2] * c->axis[i][2];
        }
    }
    LinkState fl;
    if (!b3GetLinkState(L->sm, s, c->flange, &fl)) {
        say(err, errlen, "Bullet gave no state for the flange link %d", c->flange);
        return 1;
    }
    memcpy(L->fpos, fl.frame_position, sizeof L->fpos);
    memcpy(L->fvel, fl.linear_velocity, sizeof L->fvel);
    return 0;
}

/* the robot's contact points of the last step (pybullet's getContactPoints(bodyA=robot)) */
static int contacts(Loop *L, ContactInformation *ci, char *err, long errlen) {
    Cmd cmd = b3InitRequestContactPointInformation(L->sm);
    b3SetContactFilterBodyA(cmd, L->body);
    if (submit(L, cmd, CONTACT_POINT_INFORMATION_COMPLETED, "getContactPoints", NULL, err, errlen)) return 1;
    b3GetContactPointInformation(L->sm, ci);
    return 0;
}

static int move_object(Loop *L, int o, const double *pivot, char *err, long errlen);

/* a sphere or box, its contact dynamics, and the fixed constraint that holds it where its path says */
static int create_object(Loop *L, int o, char *err, long errlen) {
    const Config *c = &L->c;
    Cmd cmd = b3CreateCollisionShapeCommandInit(L->sm);
    if (c->o_shape[o] == 0)
        b3CreateCollisionShapeAddSphere(cmd, c->o_size[o][0]);
    else
        b3CreateCollisionShapeAddBox(cmd, c->o_size[o]);
    Status s;
    if (submit(L, cmd, CREATE_COLLISION_SHAPE_COMPLETED, "createCollisionShape", &s, err, errlen)) return 1;
    const int shape = b3GetStatusCollisionShapeUniqueId(s);
    static const double zero[3] = {0, 0, 0}, unit[4] = {0, 0, 0, 1};
    cmd = b3CreateMultiBodyCommandInit(L->sm);
    b3CreateMultiBodyBase(cmd, c->o_mass[o], shape, -1, c->o_start[o], unit, zero, unit);
    if (submit(L, cmd, CREATE_MULTI_BODY_COMPLETED, "createMultiBody", &s, err, errlen)) return 1;
    const int body = L->o_body[o] = b3GetStatusBodyIndex(s);
    cmd = b3InitChangeDynamicsInfo(L->sm);
    b3ChangeDynamicsInfoSetLateralFriction(cmd, body, -1, c->o_friction[o]);
    b3ChangeDynamicsInfoSetSpinningFriction(cmd, body, -1, 0.0);
    b3ChangeDynamicsInfoSetRollingFriction(cmd, body, -1, 0.0);
    b3ChangeDynamicsInfoSetLinearDamping(cmd, body, 0.0);
    b3ChangeDynamicsInfoSetAngularDamping(cmd, body, 0.0);
    b3ChangeDynamicsInfoSetContactStiffnessAndDamping(cmd, body, -1, c->o_stiffness[o], c->o_damping[o]);
    if (submit(L, cmd, -1, "changeDynamics", NULL, err, errlen)) return 1;
    JointInfo ji;
    memset(&ji, 0, sizeof ji);
    ji.joint_type = FIXED_JOINT;
    memcpy(ji.child_frame, c->o_start[o], sizeof c->o_start[o]);
    ji.parent_frame[6] = ji.child_frame[6] = 1.0; /* unit quaternions */
    cmd = b3InitCreateUserConstraintCommand(L->sm, body, -1, -1, -1, &ji);
    if (submit(L, cmd, USER_CONSTRAINT_COMPLETED, "createConstraint", &s, err, errlen)) return 1;
    L->o_constraint[o] = b3GetStatusUserConstraintUniqueId(s);
    memcpy(L->o_pivot[o], c->o_start[o], sizeof L->o_pivot[o]);
    return move_object(L, o, c->o_start[o], err, errlen);
}

static int move_object(Loop *L, int o, const double *pivot, char *err, long errlen) {
    Cmd cmd = b3InitChangeUserConstraintCommand(L->sm, L->o_constraint[o]);
    b3InitChangeUserConstraintSetPivotInB(cmd, pivot);
    b3InitChangeUserConstraintSetMaxForce(cmd, L->c.o_max_force[o]);
    if (submit(L, cmd, -1, "changeConstraint", NULL, err, errlen)) return 1;
    memcpy(L->o_pivot[o], pivot, sizeof L->o_pivot[o]);
    return 0;
}

/* tau += J_link(q)^T F at the world point p, J's columns z_i x (p - o_i) for the joints that move the link
 * (a serial chain: Bullet's joint index <= the link's index) */
static void add_jt_f(const Loop *L, int link, const double *p, const double *F, double *tau) {
    for (int i = 0; i < L->c.n; i++) {
        if (L->c.joints[i] > link) continue;
        const double a0 = p[0] - L->origin[i][0], a1 = p[1] - L->origin[i][1], a2 = p[2] - L->origin[i][2];
        tau[i] += L->z[i][0] * (a1 * F[2] - a2 * F[1]) + L->z[i][1] * (a2 * F[0] - a0 * F[2]) +
                  L->z[i][2] * (a0 * F[1] - a1 * F[0]);
    }
}

void nsomo_panda_close(void *handle) {
    Loop *L = handle;
    if (!L) return;
    if (L->sm) b3DisconnectSharedMemory(L->sm);
    free(L->g_arg);
    free(L->g_res);
    free(L->g_iw);
    free(L->g_w);
    free(L->t_arg);
    free(L->t_res);
    free(L->t_iw);
    free(L->t_w);
    free(L);
}

void *nsomo_panda_open(const Config *c, const char *urdf, char *err, long errlen) {
    if (!b3ConnectPhysicsDirect) {
        say(err, errlen, "nsomo_panda_bind was not called");
        return NULL;
    }
    if (c->n < 1 || c->n > NMAX || !c->g_fn) {
        say(err, errlen, "the loop needs 1..%d joints and a gravity function, got %d joints", NMAX, c->n);
        return NULL;
    }
    Loop *L = calloc(1, sizeof *L);
    if (!L) {
        say(err, errlen, "out of memory");
        return NULL;
    }
    L->c = *c;
    L->g_arg = calloc((size_t)(c->g_sz_arg > 1 ? c->g_sz_arg : 1), sizeof *L->g_arg);
    L->g_res = calloc((size_t)(c->g_sz_res > 1 ? c->g_sz_res : 1), sizeof *L->g_res);
    L->g_iw = calloc((size_t)(c->g_sz_iw > 1 ? c->g_sz_iw : 1), sizeof *L->g_iw);
    L->g_w = calloc((size_t)(c->g_sz_w > 1 ? c->g_sz_w : 1), sizeof *L->g_w);
    if (c->react) {
        if (!c->terms_fn || !c->observer || !c->observer_residual || !c->observer_advance || c->debounce < 1) {
            say(err, errlen, "the reaction needs model terms, an observer and a debounce >= 1");
            nsomo_panda_close(L);
            return NULL;
        }
        L->t_arg = calloc((size_t)(c->t_sz_arg > 2 ? c->t_sz_arg : 2), sizeof *L->t_arg);
        L->t_res = calloc((size_t)(c->t_sz_res > 2 ? c->t_sz_res : 2), sizeof *L->t_res);
        L->t_iw = calloc((size_t)(c->t_sz_iw > 1 ? c->t_sz_iw : 1), sizeof *L->t_iw);
        L->t_w = calloc((size_t)(c->t_sz_w > 1 ? c->t_sz_w : 1), sizeof *L->t_w);
        if (!L->t_arg || !L->t_res || !L->t_iw || !L->t_w) {
            say(err, errlen, "out of memory");
            nsomo_panda_close(L);
            return NULL;
        }
    }
    L->sm = b3ConnectPhysicsDirect();
    if (!L->g_arg || !L->g_res || !L->g_iw || !L->g_w || !L->sm) {
        say(err, errlen, L->sm ? "out of memory" : "could not start a Bullet physics server");
        nsomo_panda_close(L);
        return NULL;
    }
    /* the set-up of PandaPlant.setup, call for call */
    Cmd cmd = b3InitPhysicsParamCommand(L->sm);
    b3PhysicsParamSetGravity(cmd, 0.0, 0.0, -c->gravity);
    if (submit(L, cmd, -1, "setGravity", NULL, err, errlen)) goto fail;
    cmd = b3InitPhysicsParamCommand(L->sm);
    b3PhysicsParamSetTimeStep(cmd, c->h);
    if (submit(L, cmd, -1, "setTimeStep", NULL, err, errlen)) goto fail;
    cmd = b3InitPhysicsParamCommand(L->sm);
    b3PhysicsParamSetNumSolverIterations(cmd, c->solver_iterations);
    if (submit(L, cmd, -1, "setPhysicsEngineParameter", NULL, err, errlen)) goto fail;
    cmd = b3LoadUrdfCommandInit(L->sm, urdf);
    b3LoadUrdfCommandSetFlags(cmd, 2 /* URDF_USE_INERTIA_FROM_FILE */);
    b3LoadUrdfCommandSetStartPosition(cmd, 0.0, 0.0, 0.0);
    b3LoadUrdfCommandSetStartOrientation(cmd, 0.0, 0.0, 0.0, 1.0);
    b3LoadUrdfCommandSetUseFixedBase(cmd, 1);
    Status s;
    if (submit(L, cmd, URDF_LOADING_COMPLETED, "loadURDF", &s, err, errlen)) goto fail;
    L->body = b3GetStatusBodyIndex(s);
    const int nj = b3GetNumJoints(L->sm, L->body);
    if (c->flange < 0 || c->flange >= nj) {
        say(err, errlen, "flange link %d is not among the URDF's %d links", c->flange, nj);
        goto fail;
    }
    for (int i = 0; i < c->n; i++)
        if (c->joints[i] < 0 || c->joints[i] >= nj) {
            say(err, errlen, "joint index %d is not among the URDF's %d joints", c->joints[i], nj);
            goto fail;
        }
    for (int link = -1; link < nj; link++) {
        cmd = b3InitChangeDynamicsInfo(L->sm);
        b3ChangeDynamicsInfoSetLinearDamping(cmd, L->body, 0.0);
        b3ChangeDynamicsInfoSetAngularDamping(cmd, L->body, 0.0);
        b3ChangeDynamicsInfoSetJointDamping(cmd, L->body, link, 0.0);
        if (submit(L, cmd, -1, "changeDynamics", NULL, err, errlen)) goto fail;
    }
    for (int i = 0; i < c->n; i++) {
        cmd = b3CreatePoseCommandInit(L->sm, L->body);
        b3CreatePoseCommandSetJointPosition(L->sm, cmd, c->joints[i], c->q0[i]);
        b3CreatePoseCommandSetJointVelocity(L->sm, cmd, c->joints[i], 0.0);
        if (submit(L, cmd, -1, "resetJointState", NULL, err, errlen)) goto fail;
    }
    cmd = b3JointControlCommandInit2(L->sm, L->body, CONTROL_MODE_VELOCITY); /* the default motors off */
    for (int i = 0; i < c->n; i++) {
        b3JointControlSetDesiredVelocity(cmd, c->dofs[i], 0.0);
        b3JointControlSetKd(cmd, c->dofs[i], 1.0);
        b3JointControlSetMaximumForce(cmd, c->dofs[i], 0.0);
    }
    if (submit(L, cmd, -1, "setJointMotorControlArray", NULL, err, errlen)) goto fail;
    if (c->n_objects < 0 || c->n_objects > OMAX) {
        say(err, errlen, "the loop takes 0..%d contact objects, got %d", OMAX, c->n_objects);
        goto fail;
    }
    for (int o = 0; o < c->n_objects; o++) /* ContactObject.create, call for call */
        if (create_object(L, o, err, errlen)) goto fail;
    if (submit(L, b3InitPerformCollisionDetectionCommand(L->sm), PERFORM_COLLISION_DETECTION_COMPLETED,
               "performCollisionDetection", NULL, err, errlen))
        goto fail;
    if (c->n_objects) {
        ContactInformation ci;
        if (contacts(L, &ci, err, errlen)) goto fail;
        for (int k = 0; k < ci.count; k++)
            for (int o = 0; o < c->n_objects; o++)
                if (ci.points[k].body_b == L->o_body[o]) {
                    say(err, errlen, "contact object #%d touches the robot at the start", o);
                    goto fail;
                }
    }
    for (int i = 0; i < c->n; i++) {
        L->at_zero[i] = c->phi1[i] / (1.0 + exp(-c->phi2[i] * c->phi3[i]));
        L->r_at_zero[i] = c->rphi1[i] / (1.0 + exp(-c->rphi2[i] * c->rphi3[i]));
    }
    if (read_state(L, err, errlen)) goto fail;
    return L;
fail:
    nsomo_panda_close(L);
    return NULL;
}

/* the controller's torque and the string's force at the current state (rows qd, dqd: the reference at t) */
static int evaluate(Loop *L, const double *qd, const double *dqd, double *tau, double *F) {
    const Config *c = &L->c;
    L->g_arg[0] = L->q;
    L->g_res[0] = tau;
    if (c->g_fn(L->g_arg, L->g_res, L->g_iw, L->g_w, 0)) return 1;
    if (c->react && L->stop && !L->holding) { /* the detector's stop (its decisions up to the last sample) */
        L->holding = 1;
        memcpy(L->hold_q, L->q, c->n * sizeof *L->q);
    }
    if (L->holding) { /* PDGravityController's "hold" reaction: the position latched at the first stop */
        qd = L->hold_q;
        dqd = NULL;
    }
    for (int i = 0; i < c->n; i++)
        tau[i] += c->kp[i] * (qd[i] - L->q[i]) + c->kd[i] * ((dqd ? dqd[i] : 0.0) - L->dq[i]);
    F[0] = F[1] = F[2] = 0.0;
    if (!c->string) return 0;
    if (!L->s_ready) { /* the mass hangs at rest length + static stretch + the pull below the flange */
        L->s_x[0] = L->fpos[0];
        L->s_x[1] = L->fpos[1];
        L->s_x[2] = L->fpos[2] - (c->s_rest + c->s_mass * c->s_g / c->s_k + c->s_pull);
        L->s_v[0] = L->s_v[1] = L->s_v[2] = 0.0;
        L->s_ready = 1;
    }
    double d[3], u[3], len2 = 0.0, rate = 0.0;
    for (int r = 0; r < 3; r++) {
        d[r] = L->s_x[r] - L->fpos[r];
        len2 += d[r] * d[r];
    }
    const double len = sqrt(len2);
    for (int r = 0; r < 3; r++) u[r] = len > 0 ? d[r] / len : (r == 2 ? -1.0 : 0.0);
    for (int r = 0; r < 3; r++) rate += (L->s_v[r] - L->fvel[r]) * u[r];
    const double stretch = len - c->s_rest > 0 ? len - c->s_rest : 0.0;
    const double mag = c->s_k * stretch + (stretch > 0 ? c->s_c * rate : 0.0);
    for (int r = 0; r < 3; r++) F[r] = mag * u[r];
    return 0;
}

/* the Sigmoid friction model (nsomo_cosim.friction.Sigmoid, Gaz et al. 2019): zero at rest (at0: its value at 0) */
static double sigmoid(double phi1, double phi2, double phi3, double at0, double v) {
    return phi1 / (1.0 + exp(-phi2 * (v + phi3))) - at0;
}

/* x measured: quantised to the step where it has one (np.round: half to even, as nearbyint by default) */
static double measure(double x, double step) { return step > 0 ? nearbyint(x / step) * step : x; }

/* the stepped loop's detection chain at this sample: the sensor (noise rows e: q, dq, tau) on the arm's state and
 * the controller's torque tau of this sample (the sensor measures the command, as build wires it), the observer's
 * model terms and rho, its residual r */
static int detect(Loop *L, const double *tau, const double *e, char *err, long errlen, long k) {
    const Config *c = &L->c;
    const int n = c->n;
    double qm[NMAX], dqm[NMAX], taum[NMAX], p[NMAX], beta[NMAX], rho[NMAX];
    for (int i = 0; i < n; i++) {
        qm[i] = measure(L->q[i] + e[i], c->resolution[0][i]);
        dqm[i] = measure(L->dq[i] + e[n + i], c->resolution[1][i]);
        taum[i] = measure(tau[i] + e[2 * n + i], c->resolution[2][i]);
        rho[i] = c->rho_sigmoid ? sigmoid(c->rphi1[i], c->rphi2[i], c->rphi3[i], L->r_at_zero[i], dqm[i]) : 0.0;
    }
    L->t_arg[0] = qm;
    L->t_arg[1] = dqm;
    L->t_res[0] = p;
    L->t_res[1] = beta;
    if (c->terms_fn(L->t_arg, L->t_res, L->t_iw, L->t_w, 0)) {
        say(err, errlen, "the observer's model terms failed at step %ld", k);
        return 1;
    }
    if (c->observer_residual(c->observer, taum, p, beta, c->rho_sigmoid ? rho : NULL, L->r)) {
        if (!err[0]) say(err, errlen, "the observer refused its inputs at step %ld", k);
        return 1;
    }
    return 0;
}

/* the detector's decision on this sample's residual (shown at the next), and the observer's step */
static int detect_step(Loop *L, double h) {
    const Config *c = &L->c;
    for (int i = 0; i < c->n; i++) {
        L->count[i] = fabs(L->r[i]) > c->threshold[i] ? L->count[i] + 1 : 0;
        L->flags[i] = L->count[i] >= c->debounce;
        if (L->flags[i]) L->stop = 1;
    }
    return c->observer_advance(c->observer, h);
}

static void write_row(const Loop *L, const double *tau, const double *F, double *row) {
    const int n = L->c.n;
    memcpy(row, L->q, n * sizeof *row);
    memcpy(row + n, L->dq, n * sizeof *row);
    memcpy(row + 2 * n, L->tau_meas, n * sizeof *row);
    memcpy(row + 3 * n, L->tau_link, n * sizeof *row);
    memcpy(row + 4 * n, L->tau_ext, n * sizeof *row);
    row[5 * n] = L->f_contact;
    row[5 * n + 1] = L->contact_link;
    memcpy(row + 5 * n + 2, L->fpos, 3 * sizeof *row);
    memcpy(row + 5 * n + 5, L->fvel, 3 * sizeof *row);
    memcpy(row + 5 * n + 8, tau, n * sizeof *row);
    memcpy(row + 6 * n + 8, F, 3 * sizeof *row);
    int link = 0; /* eq. (50): the highest flagged joint */
    for (int i = 0; i < n; i++)
        if (L->flags[i]) link = i + 1;
    row[6 * n + 11] = L->stop;
    row[6 * n + 12] = link;
    memcpy(row + 6 * n + 13, L->r, n * sizeof *row);
}

/* n_steps steps from the current state over the points t[0..n_steps] (s); qd, dqd: (n_steps + 1, n) reference
 * rows; pivots: (n_steps, n_objects, 3), each object's position at t[k + 1] for step k (NULL without objects);
 * out: (n_steps + 1, width) rows, row 0 the current point. Returns 0 or 1 + the failed step. */
long nsomo_panda_run(void *handle, long n_steps, const double *t, const double *qd, const double *dqd,
                     const double *pivots, const double *noise, double *out, char *err, long errlen) {
    Loop *L = handle;
    const Config *c = &L->c;
    const int n = c->n, width = nsomo_panda_width(n);
    double tau[NMAX], F[3];
    if (c->react && !noise) {
        say(err, errlen, "the reaction needs the sensor's noise");
        return 1;
    }
    for (long k = 0;; k++) {
        if (evaluate(L, qd + k * n, dqd + k * n, tau, F)) {
            say(err, errlen, "the gravity function failed at step %ld", k);
            return k + 1;
        }
        for (int i = 0; i < n; i++)
            if (!isfinite(tau[i])) {
                say(err, errlen, "the controller's torque of joint %d is not finite at step %ld (t = %.6g s)",
                    i + 1, k, t[k]);
                return k + 1;
            }
        if (c->react && detect(L, tau, noise + k * 3 * n, err, errlen, k)) return k + 1;
        write_row(L, tau, F, out + k * width);
        if (k == n_steps) return 0;
        double ext[NMAX] = {0};
        Cmd cmd;
        for (int o = 0; o < c->n_objects; o++) { /* ContactObject.move: a pivot set again to itself is skipped */
            const double *pivot = pivots + (k * c->n_objects + o) * 3;
            if ((pivot[0] != L->o_pivot[o][0] || pivot[1] != L->o_pivot[o][1] || pivot[2] != L->o_pivot[o][2]) &&
                move_object(L, o, pivot, err, errlen))
                return k + 1;
        }
        if (F[0] != 0.0 || F[1] != 0.0 || F[2] != 0.0) {
            cmd = b3ApplyExternalForceCommandInit(L->sm);
            b3ApplyExternalForce(cmd, L->body, c->flange, F, L->fpos, EF_WORLD_FRAME);
            if (submit(L, cmd, -1, "applyExternalForce", NULL, err, errlen)) return k + 1;
            add_jt_f(L, c->flange, L->fpos, F, ext);
        }
        double link[NMAX];
        for (int i = 0; i < n; i++) {
            double fr = c->viscous[i] * L->dq[i];
            if (c->sigmoid) fr += sigmoid(c->phi1[i], c->phi2[i], c->phi3[i], L->at_zero[i], L->dq[i]);
            link[i] = tau[i] - fr;
        }
        cmd = b3JointControlCommandInit2(L->sm, L->body, CONTROL_MODE_TORQUE);
        for (int i = 0; i < n; i++) b3JointControlSetDesiredForceTorque(cmd, c->dofs[i], link[i]);
        if (submit(L, cmd, -1, "setJointMotorControlArray", NULL, err, errlen)) return k + 1;
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        if (submit(L, b3InitStepSimulationCommand(L->sm), STEP_COMPLETED, "stepSimulation", NULL, err, errlen))
            return k + 1;
        clock_gettime(CLOCK_MONOTONIC, &t1);
        L->physics_s += (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
        L->steps++;
        L->f_contact = L->contact_link = 0.0;
        if (c->n_objects) { /* the contact forces Bullet applied in this step, at the pose it started from */
            ContactInformation ci;
            if (contacts(L, &ci, err, errlen)) return k + 1;
            double total[3] = {0, 0, 0};
            for (int m = 0; m < ci.count; m++) {
                const ContactPoint *cp = ci.points + m;
                const double touched = cp->link_a + 1 < n ? cp->link_a + 1 : n;
                if (touched > L->contact_link) L->contact_link = touched;
                double Fc[3];
                for (int r = 0; r < 3; r++) {
                    Fc[r] = cp->normal_force * cp->normal_on_b[r] + cp->friction_force1 * cp->friction_direction1[r] +
                            cp->friction_force2 * cp->friction_direction2[r];
                    total[r] += Fc[r];
                }
                add_jt_f(L, cp->link_a, cp->position_on_a, Fc, ext);
            }
            L->f_contact = sqrt(total[0] * total[0] + total[1] * total[1] + total[2] * total[2]);
        }
        if (read_state(L, err, errlen)) return k + 1;
        memcpy(L->tau_meas, tau, n * sizeof *tau);
        memcpy(L->tau_link, link, n * sizeof *link);
        memcpy(L->tau_ext, ext, n * sizeof *ext);
        if (c->react && detect_step(L, t[k + 1] - t[k])) {
            if (!err[0]) say(err, errlen, "the observer refused its step at step %ld", k);
            return k + 1;
        }
        if (c->string) {
            const double h = t[k + 1] - t[k];
            for (int r = 0; r < 3; r++) {
                L->s_v[r] += h * (-F[r] / c->s_mass + (r == 2 ? -c->s_g : 0.0));
                L->s_x[r] += h * L->s_v[r];
            }
        }
        for (int i = 0; i < n; i++)
            if (!isfinite(L->q[i]) || !isfinite(L->dq[i])) {
                say(err, errlen, "the arm's state is not finite after step %ld (t = %.6g s): joint %d", k,
                    t[k + 1], i + 1);
                return k + 1;
            }
    }
}

double nsomo_panda_physics_s(const void *handle) { return ((const Loop *)handle)->physics_s; }

long nsomo_panda_steps(const void *handle) { return ((const Loop *)handle)->steps; }
