"""``nsomo-cosim bandwidth --out DIR``: bandwidth and noise analysis of GM, SOMO, NSOMO."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import control as ct
import matplotlib.pyplot as plt
import numpy as np

from nsomo_cosim.observers import OBSERVERS, PAPER_TABLE1
from nsomo_cosim.results import result_folder, versions, write_json
from nsomo_cosim.robot_model import TwoLinkArm

from . import bandwidth as bw
from ._report import Report, fmt, save_axes

H = 1e-3
NOISE_BOUND = 6.0e-4  # the paper's uniform noise bound: std = b / sqrt(3)
DB3 = -20 * math.log10(math.sqrt(2))  # the half-power point, -3.0103 dB


def gm_section(R, folder, data):
    R.h("GM: a first-order filter")
    rows = []
    for K in (7.5, 66.5, 200.0, 1000.0):
        bc = float(ct.bandwidth(bw.gm_continuous(K), dbdrop=DB3))
        b3 = float(ct.bandwidth(bw.gm_continuous(K)))
        be = bw.discrete_bandwidth(bw.gm_discrete_euler(K, H))
        bz = bw.discrete_bandwidth(bw.gm_discrete_zoh(K, H))
        rows.append([fmt(K), fmt(bc), fmt(b3), fmt(be), f"{100 * (be / K - 1):+.2f} %", fmt(bz),
                     f"{100 * (bz / K - 1):+.3f} %"])
        data["gm_bandwidth"].append({"K": K, "continuous": bc, "continuous_minus3dB": b3, "euler_1kHz": be,
                                     "zoh_1kHz": bz})
    R.table(["K (rad/s)", "continuous −3.01 dB (rad/s)", "python-control default −3 dB", "discrete Euler, 1 kHz "
             "(as implemented)", "shift", "exact ZOH, 1 kHz", "shift"], rows)
    R.p("The continuous bandwidth is K exactly at the half-power point; python-control's default −3 dB "
        "gives K·√(10^0.3 − 1) = 0.9976 K. The implemented explicit-Euler GM, H(z) = hK/(z − 1 + hK), "
        "has a higher bandwidth than K, growing with hK (unstable for hK ≥ 2, i.e. K ≥ 2000 rad/s at 1 kHz).")
    K = 7.5
    G = bw.gm_continuous(K)
    w = 1.0
    lag = -float(np.angle(complex(G(1j * w)))) / w
    T = np.linspace(0, 2, 2001)
    _, ys = ct.step_response(G, T)
    _, yr = ct.forced_response(G, T, T)
    t63 = float(T[np.argmax(ys >= 1 - math.exp(-1))])
    ramp_lag = float(T[-1] - yr[-1])
    data["gm_responses"] = {"phase_lag_s_at_1rad_s": lag, "closed_form_atan": math.atan(1 / K) / w,
                            "step_t63_s": t63, "closed_form_1_over_K": 1 / K, "ramp_lag_s": ramp_lag}
    R.p(f"K = 7.5 rad/s: time lag on a 1 rad/s sine {lag:.4f} s (closed form atan(1/K) = {math.atan(1 / K):.4f} s); "
        f"step response reaches 63 % at {t63:.4f} s (1/K = {1 / K:.4f} s); a unit ramp lags by {ramp_lag:.4f} s "
        f"(1/K = {1 / K:.4f}).")
    fig = plt.figure(figsize=(7, 6))
    ct.bode_plot([bw.gm_continuous(7.5), bw.gm_discrete_euler(7.5, H), bw.gm_continuous(200.0),
                  bw.gm_discrete_euler(200.0, H)], omega=np.geomspace(0.1, math.pi / H, 400),
                 label=["K=7.5 continuous", "K=7.5 Euler 1 kHz", "K=200 continuous", "K=200 Euler 1 kHz"])
    fig = plt.gcf()
    fig.suptitle("GM: r/τ_ext")
    fig.savefig(folder / "gm_bode.png", dpi=110)
    plt.close("all")
    R.figure(folder / "gm_bode.png", "Bode plot of GM, continuous and discrete (1 kHz)")

    # noise
    arm = TwoLinkArm()
    M = arm.mass_matrix(np.zeros(2))
    sd = NOISE_BOUND / math.sqrt(3)
    tr = bw.gm_noise_transfers(K, H)
    gp, gt = bw.noise_gain_rms(tr["p_to_r"]), bw.noise_gain_rms(tr["tau_to_r"])
    cf = bw.gm_noise_gains_closed_form(K, H)
    sd_p = sd * np.sqrt((M**2).sum(axis=1))  # p = M dq: velocity noise on both joints
    rows = []
    for j in range(2):
        rp, rt = gp * sd_p[j], gt * sd
        rows.append([j + 1, fmt(sd_p[j]), fmt(rp), fmt(rt), fmt(math.hypot(rp, rt))])
    data["gm_noise"] = {"p_to_r_gain": gp, "tau_to_r_gain": gt, "closed_form": cf, "rows": rows}
    R.h("GM: noise in the estimate", 3)
    R.p(f"Uniform white noise of bound {NOISE_BOUND} (std {sd:.3g}) on q̇ reaches p through M(q) (at q = 0) and "
        f"then r through K(z − 1)/(z − 1 + hK) (high-pass, gain K at high frequency): l2 gain {gp:.6g} by "
        f"python-control's impulse response, {cf['p_to_r']:.6g} in closed form K√(2/(2 − hK)). Torque noise: "
        f"−hK/(z − 1 + hK), l2 gain {gt:.6g} ({cf['tau_to_r']:.6g} closed form √(hK/(2 − hK))). Position noise "
        "enters only through M(q) and β (second order for this arm). The noise floor of GM's estimate is "
        "therefore set by velocity noise times K.")
    R.table(["joint", "std of n_p (N·m·s)", "r noise from q̇ (N·m RMS)", "r noise from τ (N·m RMS)", "total"], rows)


def df_section(R, folder, data):
    R.h("SOMO and NSOMO: describing functions")
    A = np.geomspace(1e-5, 10, 200)
    P = PAPER_TABLE1["NSOMO"]
    nn = bw.nsomo_df(A, P)
    ns, ng = bw.somo_df(A)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.loglog(A, nn, label="NSOMO φ (Table 1)")
    ax.loglog(A, 10.0 * ns, label="SOMO T·|x|^½sgn (T = 10)")
    ax.loglog(A, 20.0 * ng, label="SOMO Q·sgn (Q = 20), integrated")
    ax.axhline(7.5, color="k", ls="--", label="GM K = 7.5")
    save_axes(fig, ax, folder / "describing_functions.png",
              "amplitude A of p~ (N·m·s)",
              "describing function N(A) (1/s)")
    R.figure(folder / "describing_functions.png", "Describing functions (python-control describing_function)")

    amps = np.geomspace(0.05, 50, 25)
    eq = {"GM": [7.5] * len(amps), "SOMO": [bw.somo_equivalent_bandwidth(a, PAPER_TABLE1["SOMO"]) for a in amps],
          "NSOMO": [bw.nsomo_equivalent_bandwidth(a, P) for a in amps]}
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for k, v in eq.items():
        ax.loglog(amps, v, label=k)
    save_axes(fig, ax, folder / "equivalent_bandwidth.png",
              "amplitude a of τ_ext (N·m)",
              "equivalent bandwidth (rad/s)",
              "Table 1 observers: amplitude-dependent bandwidth")
    R.figure(folder / "equivalent_bandwidth.png", "Equivalent bandwidth vs disturbance amplitude")
    rows = []
    for a in (1.0, 5.0, 20.0):
        wb = {"GM": 7.5, "SOMO": bw.somo_equivalent_bandwidth(a, PAPER_TABLE1["SOMO"]),
              "NSOMO": bw.nsomo_equivalent_bandwidth(a, P)}
        sims = {k: bw.simulated_gain(PAPER_TABLE1[k], a, wb[k]) for k in wb}
        rows.append([fmt(a)] + [f"{wb[k]:.3g} (sim gain {sims[k]:.3f})" for k in OBSERVERS])
        data["table1_equivalent_bandwidth"].append({"a": a, "bandwidth": wb, "simulated_gain_at_bandwidth": sims})
    R.table(["a (N·m)", "GM (rad/s)", "SOMO (rad/s)", "NSOMO (rad/s)"], rows)
    R.p("Each bandwidth is checked by simulating the discrete observer on a sine of that amplitude and frequency "
        "(exact momentum, 1 kHz): the measured gain should be 1/√2 = 0.707. **Finding:** with Table 1 gains the "
        "three observers are not at the same bandwidth (the paper says Figure 5 is at the same bandwidth): at "
        "5 N·m GM and SOMO are near 7 rad/s but NSOMO is near 66 rad/s, about nine times faster. SOMO's bandwidth "
        "is slew-limited (σ changes at most Q per second), ≈ 1.8 Q/a.")


def tuner_section(R, folder, data, t_final):
    from nsomo_cosim.analysis.scenarios import two_dof

    a = 5.0
    w = bw.nsomo_equivalent_bandwidth(a, PAPER_TABLE1["NSOMO"])
    tuned = bw.tune_equal_bandwidth(w, a)
    checks = {k: bw.simulated_gain(v, a, w) for k, v in tuned.items()}
    R.h("Equal-bandwidth tuning and the 2-DOF study again")
    R.p(f"Tuner: GM K = ω; NSOMO scales k (μ, α, β kept); SOMO scales Q with T = 1.6√Q (the paper's rule). Target: "
        f"NSOMO's own equivalent bandwidth ω = {w:.2f} rad/s at a = {a} N·m.")
    R.table(["observer", "parameters", "simulated gain at ω (target 0.707)"],
            [[k, ", ".join(f"{f}={float(np.asarray(getattr(v, f)).ravel()[0]):.4g}"
                           for f in ("K", "T", "Q", "k", "mu", "alpha", "beta") if hasattr(v, f)),
              f"{checks[k]:.3f}"] for k, v in tuned.items()])
    cfg0 = two_dof.load_config(t_final=t_final)
    res0 = two_dof.run(cfg0, progress=False)["metrics"]
    cfg1 = replace(cfg0, observers=tuned)
    res1 = two_dof.run(cfg1, progress=False)["metrics"]
    rows = []
    for k in OBSERVERS:
        for tag, m in (("Table 1", res0), ("equal bandwidth", res1)):
            rows.append([k, tag, f"{m[k]['iae'][0]:.3f}", f"{m[k]['iae'][1]:.3f}", f"{m[k]['j2_settle_s']:.3f}",
                         f"{m[k]['j2_chatter_rms']:.4f}"])
    data["equal_bandwidth"] = {"a": a, "w": w, "tuned": {k: {f: np.asarray(getattr(v, f)).tolist() for f in
                                                             ("K", "T", "Q", "k", "mu", "alpha", "beta", "k2")
                                                             if hasattr(v, f)} for k, v in tuned.items()},
                               "simulated_gain": checks, "paper_2dof_table1": res0, "paper_2dof_equal_bw": res1}
    R.table(["observer", "gains", "J1 IAE (N·m·s)", "J2 IAE (N·m·s)", "J2 settling (s)", "J2 chatter RMS (N·m)"],
            rows)
    R.p(f"paper-2dof ({t_final:g} s, seed 0) with Table 1 gains and with all three tuned to NSOMO's bandwidth. "
        "Read: at equal bandwidth the ranking is what these rows show, not Table 2's.")


def run_bandwidth(out, overwrite=False, t_final=20.0, progress=True):
    from tqdm import tqdm

    t0 = time.perf_counter()
    data = {"gm_bandwidth": [], "table1_equivalent_bandwidth": []}
    with result_folder(out, overwrite=overwrite) as tmp:
        R = Report("Observer bandwidth and noise analysis (python-control)")
        R.p(f"Sample time h = {H} s (1 kHz); Table 1 gains unless stated. Method notes in analysis/bandwidth.py.")
        steps = [("GM transfer functions and noise", lambda: gm_section(R, tmp, data)),
                 ("describing functions", lambda: df_section(R, tmp, data)),
                 ("equal-bandwidth tuning and paper-2dof reruns", lambda: tuner_section(R, tmp, data, t_final))]
        with tqdm(total=len(steps), desc="bandwidth", unit="section", disable=not progress) as bar:
            for what, fn in steps:
                bar.set_postfix_str(what)
                fn()
                bar.update(1)
        wall = time.perf_counter() - t0
        R.p(f"Wall time {wall:.1f} s.")
        data["wall_s"] = wall
        data["versions"] = versions()
        write_json(tmp / "bandwidth.json", data)
        R.write(tmp)
    return data
