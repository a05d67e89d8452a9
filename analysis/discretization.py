"""The observers' discretisations compared where robots run them: ``nsomo-cosim discretization --out DIR``.

For GM (``euler``, ``exact``, ``tustin``), SOMO and NSOMO (``euler``, ``implicit``), at 100 Hz and 1 kHz, each with
the inputs' three quadratures (``rectangle``, the paper's and unnamed in the keys; ``held-torque``; ``trapezoid``):

1. **2-link step test**: the 2-DOF arm of Section 5 under the paper's PD + gravity control, simulated at
   1 kHz (RK4, jumps integrated exactly) with an external torque of 0.5 N·m on both joints on
   ``[1, 3)`` s; the observers, with the paper's gains (Table 1), run on the log at the rate (every
   sample at 1 kHz, every tenth at 100 Hz: the controller of a real arm runs faster than its log).
   Noise-free, and with the paper's sensor noise (uniform, 6e-4 on q, dq and tau). Measured: the
   chatter at zero torque (RMS and peak-to-peak of ``r`` on ``[4, 6)`` s, the worse joint), the hold
   error on ``[2, 3)`` s (``mean(r) - 0.5`` and peak-to-peak), the step delay (the first sample at
   or after 1 s with ``r_1 >= 0.45`` N·m, minus 1 s) and the IAE over the run (both joints summed).
2. **paper-2dof** (Section 5: 20 s, paper's noise, the same log sampling): Table 2's metrics; and the simulated
   Panda's ``panda-impact`` contact (14 s, first strike), the loop at 1 kHz and its log at both rates.
3. **Real logs**: the residual RMS on the packaged Panda log (Gaz et al. 2019, 1 kHz, identified
   model and friction, Table 1 gains) and on the two M0609 free logs (100 Hz, the detector's gains
   for 100 Hz and its drive model); the M0609 leave-one-session-out false alarms and synthetic-pulse
   detection (fixed thresholds, safety 1.5, standard metrics) for each discretisation.

paper-2dof also gets joint 2's step delay (:func:`j2_step_delays`: 90 % of each 10 N·m jump), the one a
"step delay" criterion reads; Table 2's settling time stays as it was.

Writes ``DIR/report.md``, ``report.html`` and ``discretization.json``.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from nsomo_cosim import detector_eval as DE
from nsomo_cosim import detector_model as DM
from nsomo_cosim.disturbances import JointProfiles, Pulse, SignOfSine, paper_2dof_disturbance
from nsomo_cosim.friction import Sigmoid
from nsomo_cosim.logs import RobotExtras
from nsomo_cosim.metrics import rms
from nsomo_cosim.observers import PAPER_TABLE1, observer_from_params, run_observer
from nsomo_cosim.offline import run_offline
from nsomo_cosim.plants.panda.gaz_log import gaz_dir, load_gaz_log
from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
from nsomo_cosim.results import result_folder, versions, write_json
from nsomo_cosim.robot_model import URDFModel

from . import m0609
from ._options import add_report_command
from ._progress import Stages
from ._report import Report
from .scenarios import two_dof

#: every (observer, discretisation) pair the package ships
VARIANTS = (("GM", "euler"), ("GM", "exact"), ("GM", "tustin"), ("SOMO", "euler"), ("SOMO", "implicit"),
            ("NSOMO", "euler"), ("NSOMO", "implicit"), ("NSOMO", "exact"))
RATES_HZ = (100, 1000)
STEP = 0.5  # N·m, the step test's external torque


#: the inputs' quadratures (``nsomo_cosim.observers.QUADRATURES``); GM tustin is trapezoidal already
QUADRATURES = ("rectangle", "held-torque", "trapezoid")


def variants(gains: dict, quadratures=("rectangle",)) -> dict:
    """``{"GM euler": GMParams(...), "GM euler held-torque": ...}``: the gains of ``gains`` (name -> parameters) in
    every discretisation and each of ``quadratures`` (the rectangle unnamed; GM tustin only with it)."""
    return {f"{k} {d}" + ("" if q == "rectangle" else f" {q}"): dataclasses.replace(gains[k], discretization=d,
                                                                                   quadrature=q)
            for q in quadratures for k, d in VARIANTS if q == "rectangle" or d != "tustin"}


def loop_log(t_final: float, noise_bound: float, disturbance=None, seed: int = 0) -> dict:
    """The 2-DOF loop at 1 kHz (the paper's PD + gravity control, RK4): the observers' inputs as logged."""
    cfg = two_dof.load_config(t_final=t_final, noise_bound=noise_bound, seed=seed)
    m = two_dof.build_master(cfg, observers={}, disturbance=disturbance)
    res = m.run(t_final, record=["sensor.tau_meas", "model.p", "model.beta"], progress=False)
    truth = (disturbance or paper_2dof_disturbance()).sample(res.t)
    return {"t": res.t, "tau": res["sensor.tau_meas"], "p": res["model.p"], "beta": res["model.beta"], "truth": truth}


def observe(log: dict, rate_hz: int, params: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """Run every observer of ``params`` on ``log`` sampled at ``rate_hz``; returns ``(t, truth, residuals)``."""
    every = int(round(1.0 / (rate_hz * float(log["t"][1] - log["t"][0]))))
    sl = slice(None, None, every)
    t, tau, p, beta = log["t"][sl], log["tau"][sl], log["p"][sl], log["beta"][sl]
    res = {k: run_observer(observer_from_params(v, 2), t, tau, p, beta, backend="auto") for k, v in params.items()}
    return t, log["truth"][sl], res


def step_metrics(t, truth, r) -> dict:
    zero, hold = t >= 4.0, (t >= 2.0) & (t < 3.0)
    h = float(t[1] - t[0])
    after = np.nonzero((t >= 1.0 - 1e-9) & (r[:, 0] >= 0.9 * STEP))[0]
    return {
        "chatter_rms_nm": float(rms(r[zero], axis=0).max()),
        "chatter_p2p_nm": float(np.ptp(r[zero], axis=0).max()),
        "hold_bias_nm": float(np.abs(np.mean(r[hold] - STEP, axis=0)).max()),
        "hold_p2p_nm": float(np.ptp(r[hold], axis=0).max()),
        # the period-2 (sample-alternating) component: r_k - 2 r_(k-1) + r_(k-2) is 4A for an orbit +-A, ~0 for
        # a smooth residual (the common floor of the sampled model, which GM has as well, does not count)
        "period2_amplitude_nm": float(np.abs(np.diff(r[zero], 2, axis=0)).max() / 4.0),
        "step_delay_ms": 1e3 * (float(t[after[0]]) - 1.0) if after.size else float("nan"),
        "iae_nms": float(np.sum(np.abs(r - truth)) * h),
    }


def gm_bandwidths(gains=(7.5, 50.0, 200.0)) -> list[dict]:
    """GM's discrete transfer ``tau_ext -> r`` for a zero-order-held momentum, per discretisation (python-control):
    the continuous-equivalent pole ``-ln(z_p)/h`` and the -3 dB frequency, both against ``K`` (rad/s)."""
    import control as ct
    from scipy.optimize import brentq

    rows = []
    for rate in RATES_HZ:
        h = 1.0 / rate
        for K in gains:
            E = math.exp(-K * h)
            systems = {"euler": ct.tf([K * h], [1.0, -(1.0 - K * h)], dt=h),
                       "exact": ct.tf([1.0 - E], [1.0, -E], dt=h),
                       "tustin": ct.tf([K * h], [1.0 + K * h / 2, -(1.0 - K * h / 2)], dt=h)}
            for name, sys in systems.items():
                zp = float(np.real(ct.poles(sys)[0]))
                def gain(w, sys=sys, h=h):
                    return abs(complex(sys(np.exp(1j * w * h)))) - 1.0 / math.sqrt(2.0)
                w_n = math.pi / h * (1 - 1e-9)
                w3 = brentq(gain, 1e-9, w_n) if gain(w_n) < 0 < gain(1e-9) else float("nan")
                rows.append({"rate_hz": rate, "K": K, "discretization": name, "pole": zp,
                             "pole_bandwidth_rad_s": -math.log(zp) / h if zp > 0 else float("nan"),
                             "minus3db_rad_s": w3})
    return rows


def step_test(t_final: float = 6.0) -> dict:
    dist = JointProfiles([Pulse(1.0, 3.0, STEP), Pulse(1.0, 3.0, STEP)])
    out = {}
    for noise_name, nb in (("noise-free", 0.0), ("paper noise", 6e-4)):
        log = loop_log(t_final, nb, dist)
        for rate in RATES_HZ:
            t, truth, res = observe(log, rate, variants(PAPER_TABLE1, QUADRATURES))
            out[f"{noise_name} {rate} Hz"] = {k: step_metrics(t, truth, r) for k, r in res.items()}
    return out


def j2_step_delays(t, truth, r) -> list[float]:
    """paper-2dof's joint-2 step delays (s): per jump of ``5 sgn(sin t)``, the first sample at or after it where
    ``r_2`` has covered 90 % of the jump, minus the jump's time (nan if never)."""
    h = float(t[1] - t[0])
    out = []
    for j in (x for x in SignOfSine(5.0, 1.0).step_times(0.0, float(t[-1])) if x > 0):
        i0 = int(np.ceil(j / h - 1e-9))
        if i0 + 1 >= t.size:
            break
        new = truth[i0 + 1, 1]
        idx = np.nonzero((r[i0:, 1] - 0.8 * new) * np.sign(new) >= 0)[0]  # old + 0.9 (new - old), old = -new
        out.append(float(t[i0 + idx[0]] - j) if idx.size else float("nan"))
    return out


def paper_2dof(t_final: float = 20.0) -> dict:
    log = loop_log(t_final, 6e-4)
    out = {}
    for rate in RATES_HZ:
        t, truth, res = observe(log, rate, variants(PAPER_TABLE1, QUADRATURES))
        rows = {}
        for k, r in res.items():
            rows[k] = two_dof.compute_metrics(t, 1.0 / rate, truth, r)
            d = j2_step_delays(t, truth, r)
            rows[k].update(j2_step_delay_s=float(np.mean(d)), j2_step_delay_max_s=float(np.max(d)))
        out[f"{rate} Hz"] = rows
    return out


def panda_impact(tmp, t_final: float = 14.0) -> dict:
    """The simulated Panda's ``panda-impact`` contact (the cushion strikes the elbow at 9 s; Table 1 gains, the
    scenario's sensors and model error): the loop at 1 kHz, every discretisation run on its log at 1 kHz and
    100 Hz. Delay (cross-correlation) and RMS error against the ground truth on joint 2 over the contact window,
    and the RMS residual over [1, 8] s (no contact) on the worst joint."""
    from nsomo_cosim.metrics import xcorr_delay

    from .panda_scenarios import REPORT_JOINTS, build, contact_setup, panda_urdfs

    name = "panda-impact"
    objects, traj, bottle = contact_setup(name, URDFModel(panda_urdfs(tmp)[1]))
    m, _ = build(name, tmp, objects=objects, trajectory=traj, bottle=bottle, observers={"GM": PAPER_TABLE1["GM"]})
    res = m.run(t_final, record=["plant.tau_ext", "sensor.tau_meas", "model.p", "model.beta", "rho.rho"],
                progress=False)
    for f in ("panda_nominal.urdf", "panda_true.urdf"):
        (tmp / f).unlink()
    j = REPORT_JOINTS[name][0] - 1
    out = {}
    for rate in RATES_HZ:
        every = int(round(1.0 / (rate * 1e-3)))
        sl = slice(None, None, every)
        t, truth = res.t[sl], res["plant.tau_ext"][sl]
        h = 1.0 / rate
        active = np.nonzero(np.abs(truth).max(axis=1) > 0.05 * np.abs(truth).max())[0]
        i0, i1 = max(active[0] - int(0.5 / h), 0), min(active[-1] + int(0.5 / h), t.size - 1)
        free = (t >= 1.0) & (t <= 8.0)
        rows = {}
        for k, par in variants(PAPER_TABLE1, QUADRATURES).items():
            r = run_observer(observer_from_params(par, 7), t, res["sensor.tau_meas"][sl], res["model.p"][sl],
                             res["model.beta"][sl], res["rho.rho"][sl], backend="auto")
            rows[k] = {"delay_s": float(xcorr_delay(r[:, j], truth[:, j], h, i0, i1, max_lag_s=0.5)),
                       "rms_error_nm": float(rms(r[i0:i1, j] - truth[i0:i1, j])),
                       "rms_free_nm": float(rms(r[free], 0).max())}
        out[f"{rate} Hz"] = rows
    return out


def panda_log_noise(tmp) -> dict:
    """Residual RMS per joint (N·m) on the real Panda log for every discretisation (collision-free)."""
    log = load_gaz_log(gaz_dir())
    P = load_parameters(gaz_dir() / "parameters.json")
    model = URDFModel(write_urdf(tmp / "panda_gaz2019.urdf", P, collision="none"))
    extras = RobotExtras(robot="panda_gaz2019", friction=Sigmoid(P.phi1, P.phi2, P.phi3))
    res = run_offline(log, model, extras, observers=variants(PAPER_TABLE1, QUADRATURES))
    (tmp / "panda_gaz2019.urdf").unlink()
    return {k: rms(r, axis=0).tolist() for k, r in res["estimates"].items()}


def m0609_study(safety: float = 1.5) -> dict:
    urdf, S = m0609.sessions()
    obs = variants(DM.default_observers(100.0), QUADRATURES)
    model = DM.identify(urdf, S, obs, "fixed", safety, "doosan_m0609")
    noise = {s.name: {k: rms(r, axis=0).tolist()
                      for k, r in DM.residuals(s, model.drive, obs).items()} for s in S}
    loso = DE.leave_one_out(urdf, S, obs, rule="fixed", safety=safety)
    return {"residual_rms_nm": noise, "leave_one_session_out": loso, "safety": safety}


def run_report(out, overwrite: bool = False, quick: bool = False, progress: bool = True) -> dict:
    t0 = time.perf_counter()
    say = Stages(progress)
    with result_folder(out, overwrite=overwrite) as tmp:
        say("the 2-link step test")
        data = {"step_test": step_test()}
        say("paper-2dof with every discretisation")
        data["paper_2dof"] = paper_2dof(8.0 if quick else 20.0)
        say("GM bandwidths")
        data["gm_bandwidth"] = gm_bandwidths()
        if not quick:
            say("the simulated Panda impact")
            data["panda_impact"] = panda_impact(tmp)
            say("the real Panda log's residual noise")
            data["panda_log_residual_rms_nm"] = panda_log_noise(tmp)
            say("the M0609 leave-one-session-out study")
            data["m0609"] = m0609_study()
        data["wall_s"] = time.perf_counter() - t0
        data["versions"] = versions()
        write_json(tmp / "discretization.json", data)
        _write_report(tmp, data, quick)
    return data


def _fmt(x, nd=3):
    return "n/a" if x is None or not np.isfinite(x) else (f"{x:.{nd}g}" if abs(x) < 1e-3 and x != 0 else f"{x:.{nd}f}")


def _write_report(tmp, data, quick):
    R = Report("Observer discretisations: chatter, delay, accuracy and detection")
    R.p("Regenerate with `nsomo-cosim discretization --out DIR`" + (" (this is the `--quick` run: paper-2dof over "
        "8 s, no real logs)" if quick else "") + ". Definitions in `analysis/discretization.py`; the schemes in "
        "`nsomo_cosim/observers.py` and docs/discretization.md.")
    R.h("2-link step test (0.5 N·m on [1, 3) s, Table 1 gains)")
    for cond, rows in data["step_test"].items():
        R.p(f"**{cond}**")
        R.table(["observer", "at 0: RMS (N·m)", "peak-to-peak (N·m)", "period-2 amplitude (N·m)",
                 "hold bias (N·m)", "hold p-p (N·m)", "step delay (ms)", "IAE (N·m·s)"],
                [[k, _fmt(v["chatter_rms_nm"]), _fmt(v["chatter_p2p_nm"]), _fmt(v["period2_amplitude_nm"]),
                  _fmt(v["hold_bias_nm"]), _fmt(v["hold_p2p_nm"]), _fmt(v["step_delay_ms"], 1), _fmt(v["iae_nms"])]
                 for k, v in rows.items()])
    R.h("GM: effective bandwidth of each discretisation (zero-order-held momentum)")
    R.p("The continuous-equivalent pole −ln(z_p)/h and the −3 dB frequency of the discrete transfer τ_ext → r "
        "(python-control), against the gain K. Only 'exact' has the pole of K/(s + K).")
    R.table(["rate", "K (rad/s)", "discretisation", "pole bandwidth (rad/s)", "vs K", "−3 dB (rad/s)"],
            [[f"{b['rate_hz']} Hz", _fmt(b["K"], 1), b["discretization"], _fmt(b["pole_bandwidth_rad_s"], 2),
              f"{100 * (b['pole_bandwidth_rad_s'] / b['K'] - 1):+.2f} %" if np.isfinite(b["pole_bandwidth_rad_s"])
              else f"pole {b['pole']:.3g}", _fmt(b["minus3db_rad_s"], 2)]
             for b in data["gm_bandwidth"]])
    R.h("paper-2dof (Section 5, uniform noise 6e-4)")
    for rate, rows in data["paper_2dof"].items():
        R.p(f"**{rate}**")
        R.table(["observer", "IAE j1 / j2 (N·m·s)", "j1 delay (s)", "j2 step delay, 90 %: mean / max (s)",
                 "j2 settle (s)", "j2 chatter RMS (N·m)"],
                [[k, " / ".join(_fmt(x) for x in v["iae"]), _fmt(v["j1_delay_s"]),
                  f"{_fmt(v['j2_step_delay_s'])} / {_fmt(v['j2_step_delay_max_s'])}", _fmt(v["j2_settle_s"]),
                  _fmt(v["j2_chatter_rms"])] for k, v in rows.items()])
    if "panda_impact" in data:
        R.h("Simulated Panda, panda-impact (the cushion at 9 s; joint 2; Table 1 gains)")
        for rate, rows in data["panda_impact"].items():
            R.p(f"**{rate}**")
            R.table(["observer", "delay (s)", "RMS error in contact (N·m)", "RMS residual without contact (N·m)"],
                    [[k, _fmt(v["delay_s"]), _fmt(v["rms_error_nm"]), _fmt(v["rms_free_nm"])] for k, v in rows.items()])
    if "panda_log_residual_rms_nm" in data:
        R.h("Residual RMS on the real Panda log (1 kHz, collision-free; N·m per joint)")
        R.table(["observer", "RMS per joint (N·m)"],
                [[k, np.round(v, 3).tolist()] for k, v in data["panda_log_residual_rms_nm"].items()])
    if "m0609" in data:
        M = data["m0609"]
        R.h("Doosan M0609 (100 Hz): residual RMS and leave-one-session-out detection")
        R.table(["observer"] + [f"RMS on {s} (N·m)" for s in M["residual_rms_nm"]],
                [[k] + [np.round(M["residual_rms_nm"][s][k], 3).tolist() for s in M["residual_rms_nm"]]
                 for k in next(iter(M["residual_rms_nm"].values()))])
        R.p(f"Fixed thresholds, safety {M['safety']}, identified on the other session; standard metrics. Pulses: "
            "the study's trapezoids, amplitude 2 × the largest threshold among all the observers below (the same "
            "pulses for every discretisation).")
        R.table(["left out", "observer", "false-alarm samples", "pulses", "delay median / max (ms)",
                 "thresholds (N·m)"],
                [[r["left_out"], k, f"{v['false_alarm_samples']} ({100 * v['false_alarm_fraction']:.2f} %)",
                  f"{v['pulses_detected']}/{v['pulses']}", f"{v['median_delay_ms']:.0f} / {v['max_delay_ms']:.0f}",
                  np.round(v["thresholds_nm"], 1).tolist()] for r in M["leave_one_session_out"]
                 for k, v in r["observers"].items()])
    R.write(tmp)


def register(sub):
    p = add_report_command(sub, "discretization", "the observers' discretisations (euler, implicit, exact, tustin) at "
                           "100 Hz and 1 kHz: chatter, delay, IAE, real-log noise, M0609 detection",
                           "Compare every observer discretisation on the 2-link step test, paper-2dof and the "
                           "packaged real logs.", quick="paper-2dof over 8 s and no real logs (for tests)")

    def _cmd(args):
        d = run_report(args.out, overwrite=args.overwrite, quick=args.quick)
        for k, v in d["step_test"]["noise-free 100 Hz"].items():
            print(f"100 Hz, noise-free: {k:15s} chatter p-p {v['chatter_p2p_nm']:.3g} N·m, step delay "
                  f"{v['step_delay_ms']:.0f} ms")
        print(f"wrote {args.out}/report.md, report.html, discretization.json in {d['wall_s']:.0f} s")
        return 0

    p.set_defaults(func=_cmd)
