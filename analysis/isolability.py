"""``nsomo-cosim isolability --out DIR``: where on the Panda can eq. (50) name the touched link at all?

Eq. (50) isolates a collision as the highest joint whose residual leaves its threshold. A contact on
link i never loads joints i+1..n (their Jacobian columns are zero), so eq. (50) can name link i only
if the contact force has a moment about joint i's axis above joint i's threshold. This analysis
takes the observers out of the question: it applies eq. (50) to the *exact* external torque
``tau = J_i(p)^T F`` of a normal push ``F = -f n`` at every triangle of every link's collision mesh
(pybullet_data's Panda meshes, the plant's geometry), over a set of configurations, and reports per
link the fraction of its surface area where eq. (50) names link i, a lower link, or nothing (the push
is below every threshold). It is the upper bound of any joint-torque isolation with those thresholds:
an observer only adds lag, noise and model error.

Whether eq. (50) names link i does not depend on the pose: joints beyond i carry nothing, so it
names i exactly when ``|tau_i| = f |z_i · (r × n)|`` exceeds joint i's threshold, and the point, the
normal and joint i's axis are all fixed in link i's frame. The poses only decide between "a lower
link" and "nothing" (the moments about joints 1..i-1).

Conditions (stated in the report): push force ``--force`` N (default 10 and 50 N), thresholds per
joint (default: the half-widths of a TVDT file if ``--tvdt`` is given, else 0.5 N·m on joints 1-4 and
0.2 N·m on joints 5-7, the order of the margins ``nsomo-cosim detect`` identifies), the home pose and
``--poses`` (100) random poses inside the joint limits (seeded).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ._report import Report, save_axes

DEFAULT_THRESHOLDS = np.array([0.5, 0.5, 0.5, 0.5, 0.2, 0.2, 0.2])  # N·m

def _joint_range():
    from nsomo_cosim.plants.panda.urdf import JOINT_LIMITS

    lim = np.array(JOINT_LIMITS)
    return lim[:, 0], lim[:, 1]


Q_MIN, Q_MAX = _joint_range()  # rad


def link_surface(link):
    """Triangle centroids, outward normals and areas of link ``link``'s collision mesh (joint frame)."""
    from nsomo_cosim.plants.panda.urdf import collision_mesh

    V, T, n = collision_mesh(link)
    P = V[T]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    return P.mean(axis=1), n, area


def isolability(model, poses, thresholds, force):
    """Per link 1..7, area fractions (over ``poses``) where eq. (50) on the exact torque of a normal
    push of ``force`` N names: the link itself, a lower link, nothing; and the median lever arm
    ``|tau_i| / f`` about the link's own joint (m)."""
    from nsomo_cosim.detection import isolate

    thr = np.asarray(thresholds, float)
    out = {}
    for link in range(1, 8):
        c, n, area = link_surface(link)
        res = {"right": 0.0, "lower": 0.0, "none": 0.0}
        lever = []
        for q in poses:
            R, o = model.placement(q, link)
            pw, nw = c @ R.T + o, n @ R.T
            tau = model.contact_torques(q, link, pw, -force * nw)
            got = isolate(np.abs(tau) > thr)
            w = area / area.sum() / len(poses)
            res["right"] += float(w[got == link].sum())
            res["lower"] += float(w[(got > 0) & (got < link)].sum())
            res["none"] += float(w[got == 0].sum())
            if np.any(got > link):
                raise AssertionError(f"a push on link {link} loaded joint {got.max()}: the Jacobian is wrong")
            lever.append(np.abs(tau[:, link - 1]) / force)
        res["median_lever_arm_m"] = float(np.median(np.concatenate(lever)))
        out[f"link{link}"] = res
    return out


def run_isolability(out, forces=(10.0, 50.0), n_poses=100, tvdt=None, seed=0, overwrite=False):
    from nsomo_cosim.analysis import panda_scenarios as S
    from nsomo_cosim.results import result_folder, versions, write_json
    from nsomo_cosim.robot_model import URDFModel
    from nsomo_cosim.thresholds import TVDT

    t0 = time.perf_counter()
    if tvdt is not None:
        T = TVDT.load(tvdt, n=7)
        thr, thr_src = 0.5 * (T.v_upper + T.v_lower), f"half-widths of {Path(tvdt).name}"
    else:
        thr, thr_src = DEFAULT_THRESHOLDS, "0.5 N·m (joints 1-4), 0.2 N·m (joints 5-7)"
    rng = np.random.default_rng(seed)
    poses = [S.Q_HOME] + list(rng.uniform(Q_MIN, Q_MAX, (n_poses, 7)))
    with result_folder(out, overwrite=overwrite) as tmp:
        model = URDFModel(S.panda_urdfs(tmp)[2])  # the plant's geometry and kinematics
        results = {f"{f:g}N": isolability(model, poses, thr, f) for f in forces}
        wall = time.perf_counter() - t0
        write_json(tmp / "isolability.json", {"results": results, "thresholds_nm": thr.tolist(),
                                              "thresholds": thr_src, "poses": len(poses), "seed": seed,
                                              "wall_s": wall, "versions": versions()})
        R = Report("Isolability of eq. (50) on the Panda: exact external torques of normal pushes")
        R.p(f"Eq. (50) applied to the exact torque J(p)ᵀF of a normal push at every triangle of each link's "
            f"collision mesh, area-weighted, over the home pose and {n_poses} random poses (seed {seed}). "
            f"Thresholds: {thr_src}. No observer: this is the best any joint-torque isolation can do. "
            f"'Names it' does not depend on the pose (only the moment about the link's own joint counts, and "
            f"that is fixed in the link's frame); the poses split the rest into 'a lower link' and 'nothing'. "
            f"Wall {wall:.1f} s.")
        rows = []
        for link in range(1, 8):
            row = [link]
            for f in forces:
                r = results[f"{f:g}N"][f"link{link}"]
                row += [f"{100 * r['right']:.0f} %", f"{100 * r['lower']:.0f} %", f"{100 * r['none']:.0f} %"]
            row.append(f"{1000 * results[f'{forces[0]:g}N'][f'link{link}']['median_lever_arm_m']:.0f}")
            rows.append(row)
        head = ["link"] + [f"{f:g} N: {k}" for f in forces for k in ("names it", "names a lower link", "nothing")]
        R.table(head + ["median lever arm about its own joint (mm)"], rows)
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.5))
        x = np.arange(1, 8)
        for k, (f, c) in enumerate(zip(forces, ("tab:blue", "tab:orange"), strict=False)):
            ax.bar(x + (k - 0.5) * 0.38, [100 * results[f"{f:g}N"][f"link{i}"]["right"] for i in x], 0.38,
                   color=c, label=f"{f:g} N push")
        ax.set_ylim(0, 100)
        save_axes(fig, ax, tmp / "isolability.png", "touched link", "surface where eq. (50) names it (%)")
        R.figure(tmp / "isolability.png", "Share of each link's surface where eq. (50) can name it")
        R.write(tmp)
    return results, wall
