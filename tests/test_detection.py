import json

import numpy as np
import pytest

from nsomo_cosim import detection as D
from nsomo_cosim import thresholds as Th
from nsomo_cosim.block import Block


def _synthetic(N=4000, n=2, seed=0, noise=0.05):
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 1e-3
    q = np.sin(t)[:, None] * np.array([1.0, 0.5])
    dq = np.cos(1.7 * t)[:, None] * np.array([1.0, 0.5])
    ddq = -q + 0.3 * np.sin(5 * t)[:, None]
    theta = np.array([[0.2, 1.5, -0.5, 0.8, 0.3], [0.0, 0.7, 0.4, -0.2, 0.1]])
    W = Th.regressor(q, dq, ddq, 0.5)
    r = np.einsum("kij,ij->ki", W, theta) + rng.uniform(-noise, noise, (N, n))
    return t, q, dq, ddq, r, theta


def test_regressor_closed_form():
    W = Th.regressor(np.array([[-0.5]]), np.array([[2.0]]), np.array([[-3.0]]), 0.25)
    np.testing.assert_allclose(W[0, 0], [3.0, 4.0, 0.5, np.exp(-1.0), 1.0])
    assert Th.regressor(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), 1.0)[0, 0, 4] == 0.0


def test_identification_recovers_known_coefficients_and_the_noise_bound():
    t, q, dq, ddq, r, theta = _synthetic(noise=0.0)
    # exact data: with no collinearity tolerance every feature is kept and the coefficients are recovered
    T = Th.identify_tvdt(r, q, dq, ddq, gammas=(0.5,), safety=1.0, collinearity_tol=0.0)
    np.testing.assert_allclose(T.theta, theta, atol=1e-7)
    t, q, dq, ddq, r, theta = _synthetic()
    T = Th.identify_tvdt(r, q, dq, ddq, gammas=(0.5,), safety=1.0)
    # the margins are the largest excursions of uniform noise of bound 0.05 N·m: close to 0.05 (closed form)
    assert np.all(np.abs(T.v_upper - 0.05) < 0.006) and np.all(np.abs(T.v_lower - 0.05) < 0.006)
    assert T.fit["joint1"]["r2"] > 0.99
    # a fresh noise realisation (not the identification data) stays inside the envelope with a 1.2 margin
    _, _, _, _, r2, _ = _synthetic(seed=7)
    assert not D.indicator(r2, *T.with_margins(1.2).envelope(q, dq, ddq)).any()


def test_gamma_chosen_by_fit():
    t, q, dq, ddq, r, _ = _synthetic()
    T = Th.identify_tvdt(r, q, dq, ddq, gammas=(0.05, 0.5, 5.0))
    assert T.gamma == 0.5


def test_indicator_isolation_events_debounce():
    r = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0], [0.0, 0.0]])
    flags = D.indicator(r, -1.0, 1.0)
    np.testing.assert_array_equal(D.isolate(flags), [0, 1, 2, 0])
    ev = D.events(np.arange(4) * 0.1, flags, r)
    assert len(ev) == 1 and ev[0]["joints"] == [1, 2] and ev[0]["link"] == 2 and ev[0]["peak_nm"] == 3.0
    np.testing.assert_array_equal(D.debounce(flags, 2)[:, 0], [False, False, True, False])


def test_save_load_and_bad_files(tmp_path):
    t, q, dq, ddq, r, _ = _synthetic()
    T = Th.identify_tvdt(r, q, dq, ddq, robot="arm2")
    T.save(tmp_path / "t.json")
    U = Th.TVDT.load(tmp_path / "t.json", robot="arm2", n=2)
    np.testing.assert_array_equal(U.theta, T.theta)
    with pytest.raises(ValueError, match="for robot 'arm2', not 'panda'"):
        Th.TVDT.load(tmp_path / "t.json", robot="panda")
    with pytest.raises(ValueError, match="has 2 joints"):
        Th.TVDT.load(tmp_path / "t.json", n=7)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="malformed TVDT file"):
        Th.TVDT.load(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="TVDT file not found"):
        Th.TVDT.load(tmp_path / "missing.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "x"}))
    with pytest.raises(ValueError, match="not a nsomo-cosim TVDT"):
        Th.TVDT.load(tmp_path / "other.json")


def test_identification_refuses_bad_data():
    t, q, dq, ddq, r, _ = _synthetic()
    with pytest.raises(ValueError, match="too few"):
        Th.identify_tvdt(r[:20], q[:20], dq[:20], ddq[:20])
    r2 = r.copy()
    r2[7, 1] = np.nan
    with pytest.raises(ValueError, match="row 7"):
        Th.identify_tvdt(r2, q, dq, ddq)
    with pytest.raises(ValueError, match="rank deficient"):  # |ddq| == |q|: two features collinear
        Th.identify_tvdt(r, q, dq, -q, strict=True)
    T = Th.identify_tvdt(r, q, dq, -q)  # by default one of the collinear pair is dropped and reported
    assert {"|ddq|", "|q|"} & set(T.fit["joint1"]["dropped"])
    assert not {"|ddq|", "|q|"} <= set(T.fit["joint1"]["dropped"])
    lo, up = T.envelope(q, dq, -q)
    assert np.all((r >= lo - 1e-12) & (r <= up + 1e-12))
    z = np.zeros_like(q)  # a static pose: only the constant term is identifiable, and that is what is fitted
    T = Th.identify_tvdt(r, z, z, z)
    assert np.count_nonzero(T.theta[0]) == 1 and T.theta[0, 3] == pytest.approx(r[:, 0].mean())


def test_needed_safety_is_the_smallest_containing_factor():
    """By definition: the envelope with margins x s contains every residual, and with a slightly smaller
    factor it does not (data noisier than the identification data, so s > 1 is needed)."""
    t, q, dq, ddq, r, _ = _synthetic()
    half = len(t) // 2
    T = Th.identify_tvdt(r[:half], q[:half], dq[:half], ddq[:half], safety=1.0)
    rb = r[half:] + np.random.default_rng(5).normal(0, 0.05, r[half:].shape)
    s = Th.needed_safety(T, rb, q[half:], dq[half:], ddq[half:])
    assert s > 1.01
    inside = ~D.indicator(rb, *T.with_margins(s * (1 + 1e-9)).envelope(q[half:], dq[half:], ddq[half:]))
    assert inside.all()
    assert D.indicator(rb, *T.with_margins(s * 0.999).envelope(q[half:], dq[half:], ddq[half:])).any()
    # cross-validation: no smaller than what any left-out fold needs, times the stated extra
    cv = Th.cross_validated_safety(r, q, dq, ddq, folds=2, extra=1.05)
    T1 = Th.identify_tvdt(r[half:], q[half:], dq[half:], ddq[half:], safety=1.0)
    assert cv >= 1.05 * Th.needed_safety(T1, r[:half], q[:half], dq[:half], ddq[:half]) - 1e-12


def test_barely_moving_joint_gives_bounded_coefficients():
    """A joint that only sees sensor noise (|dq| ~ 1e-3 rad/s, like the Panda's joint 5 on the circle):
    exp(-gamma dq²), sgn|dq| and dq² are nearly collinear. The residual is pure noise, so the identified
    centre must stay near zero when that joint later moves at 0.03 rad/s; an unrestricted fit used
    cancelling coefficients of ~1e4-1e5 N·m there and moved the centre by ~1 N·m."""
    rng = np.random.default_rng(1)
    N = 20000
    q = rng.normal(0, 4e-4, (N, 1))
    dq = rng.normal(0, 1e-3, (N, 1))
    ddq = rng.normal(0, 0.05, (N, 1))
    r = rng.uniform(-0.05, 0.05, (N, 1))
    moving = np.linspace(-0.03, 0.03, 101)[:, None]
    T = Th.identify_tvdt(r, q, dq, ddq, gammas=(10.0,), safety=1.0)
    c = T.center(np.zeros_like(moving), moving, np.zeros_like(moving))
    assert np.abs(c).max() < 0.05  # N·m: within the noise bound
    assert T.fit["joint1"]["dropped"]
    # the unrestricted fit (no collinearity tolerance) on the same data is what this guards against
    # (and clipping the features to their identified range, which bounds even that fit)
    U = Th.identify_tvdt(r, q, dq, ddq, gammas=(10.0,), safety=1.0, collinearity_tol=0.0)
    unclipped = Th.TVDT(U.theta, U.v_upper, U.v_lower, U.gamma)
    cu = unclipped.center(np.zeros_like(moving), moving, np.zeros_like(moving))
    assert np.abs(U.theta).max() > 1e3 and np.ptp(cu) > 0.5
    assert np.ptp(U.center(np.zeros_like(moving), moving, np.zeros_like(moving))) < 0.05


def test_envelope_never_extrapolates_beyond_identified_features(tmp_path):
    t, q, dq, ddq, r, _ = _synthetic()
    T = Th.identify_tvdt(r, q, dq, ddq, gammas=(0.5,))
    W = Th.regressor(q, dq, ddq, 0.5)
    np.testing.assert_array_equal(T.w_min, W.min(axis=0))
    np.testing.assert_array_equal(T.w_max, W.max(axis=0))
    # a 10x larger acceleration than ever identified gives the centre of the largest one identified
    big = np.array([[10 * np.abs(ddq[:, 0]).max(), 10 * np.abs(ddq[:, 1]).max()]])
    edge = np.array([[np.abs(ddq[:, 0]).max(), np.abs(ddq[:, 1]).max()]])
    z = np.zeros((1, 2))
    np.testing.assert_allclose(T.center(z, z, big), T.center(z, z, edge))
    # an unclipped copy extrapolates linearly (b0 times the excess)
    U = Th.TVDT(T.theta, T.v_upper, T.v_lower, T.gamma)
    np.testing.assert_allclose((U.center(z, z, big) - U.center(z, z, edge))[0], T.theta[:, 0] * (big - edge)[0])
    # the range survives the file; a v1 file (no range) loads without clipping
    T.save(tmp_path / "t.json")
    L = Th.TVDT.load(tmp_path / "t.json")
    np.testing.assert_array_equal(L.w_max, T.w_max)
    d = json.loads((tmp_path / "t.json").read_text())
    d["format"] = "nsomo-cosim TVDT v1"
    del d["w_min"], d["w_max"]
    (tmp_path / "v1.json").write_text(json.dumps(d))
    assert np.all(np.isinf(Th.TVDT.load(tmp_path / "v1.json").w_max))
    with pytest.raises(ValueError, match="w_min > tvdt.w_max for joint 1"):
        Th.TVDT(T.theta, T.v_upper, T.v_lower, T.gamma, w_min=T.w_max + 1, w_max=T.w_max)
    d["w_min"] = [[0.0] * 4] * 2
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="w_min must be an"):
        Th.TVDT.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match=r"v_lower must hold one value or one per joint \(2\), got shape \(3,\)"):
        Th.TVDT(T.theta, T.v_upper, [0.1, 0.2, 0.3], T.gamma)


def test_several_observers_at_once_equal_one_at_a_time():
    """identify_tvdts shares the regressor and the factorisation but not the fits: each observer's TVDT (its
    own gamma, coefficients, margins, fit report) equals identifying it alone, and a known theta is recovered
    for the noise-free one."""
    t, q, dq, ddq, r0, theta = _synthetic(noise=0.0)
    r1 = _synthetic(noise=0.2, seed=3)[4] + 0.3 * np.sin(40 * t)[:, None]
    both = Th.identify_tvdts({"a": r0, "b": r1}, q, dq, ddq, collinearity_tol=0.0)
    for name, r in (("a", r0), ("b", r1)):
        alone = Th.identify_tvdt(r, q, dq, ddq, collinearity_tol=0.0, observer=name)
        assert both[name].gamma == alone.gamma and both[name].observer == name
        for f in ("theta", "v_upper", "v_lower", "w_min", "w_max"):
            np.testing.assert_allclose(getattr(both[name], f), getattr(alone, f), rtol=1e-10, atol=1e-12, err_msg=f)
        assert both[name].fit["joint2"]["dropped"] == alone.fit["joint2"]["dropped"]
        np.testing.assert_allclose(both[name].fit["joint1"]["rms_fit_nm"], alone.fit["joint1"]["rms_fit_nm"],
                                   rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(both["a"].theta, theta, atol=1e-8)
    assert both["a"].gamma == 0.5
    with pytest.raises(ValueError, match=r"r \(b\) has NaN or inf at row 9"):
        bad = r1.copy()
        bad[9, 0] = np.nan
        Th.identify_tvdts({"a": r0, "b": bad}, q, dq, ddq)


class _Replay(Block):
    """Recorded r, q, dq played back: row k at t_k."""

    outputs = ("r", "q", "dq")

    def __init__(self, name, rows):
        super().__init__(name)
        self.rows, self.k = rows, 0

    def setup(self, t0):
        self.k = 0
        self.evaluate(t0)

    def evaluate(self, t):
        self.y.update({key: v[self.k] for key, v in self.rows.items()})

    def do_step(self, t, h):
        self.k += 1


@pytest.mark.parametrize("kind", ["fixed", "tvdt"])
def test_detector_after_the_loop_equals_stepping(kind):
    """The Detector run after the loop (run_trajectory: fixed thresholds vectorised, a TVDT stepped) gives every
    flag, link and stop of the stepped block, row for row (the unit delay and the debounce included)."""
    from nsomo_cosim.blocks import Detector
    from nsomo_cosim.master import Master

    rng = np.random.default_rng(4)
    N, n = 600, 3
    t = np.arange(N) * 1e-3
    q = np.sin(np.outer(t, [1.0, 2.0, 3.0]))
    dq = np.cos(np.outer(t, [1.0, 2.0, 3.0]))
    r = rng.normal(0, 0.3, (N, n))
    r[200:230, 1] += 3.0  # a contact on joint 2, and a short blip on joint 3 that the debounce drops
    r[400:402, 2] += 3.0
    if kind == "fixed":
        det = Detector("det", n, threshold=[1.5, 1.5, 1.5], debounce=3)
    else:
        ddq = np.gradient(dq, t, axis=0)
        det = Detector("det", n, tvdt=Th.identify_tvdt(rng.normal(0, 0.3, (N, n)), q, dq, ddq, gammas=(0.5,)),
                       debounce=3)
    out = {}
    for defer in (False, True):
        m = Master(1e-3).add(_Replay("rec", {"r": r, "q": q, "dq": dq}), det)
        m.interconnect([("rec.r", "det.r"), ("rec.q", "det.q"), ("rec.dq", "det.dq")])
        assert m.deferred() == ["det"]  # its outputs reach no stepped block
        out[defer] = m.run((N - 1) * 1e-3, record=["det.flags", "det.link", "det.stop"], progress=False, defer=defer)
    for key in ("det.flags", "det.link", "det.stop"):
        np.testing.assert_array_equal(out[True][key], out[False][key], err_msg=key)
    stop = out[False]["det.stop"]
    assert stop[0] == 0 and stop[-1] == 1 and (np.diff(stop) >= 0).all()
    if kind == "fixed":
        assert int(np.argmax(stop > 0)) == 203  # raised at sample 202 (third in a row), shown one sample later
        assert out[False]["det.link"][210] == 2 and not out[False]["det.flags"][405, 2]  # the blip: debounced away


def test_the_indicator_is_strict_at_the_bounds():
    """Eq. (49) flags a residual that leaves the envelope: on the bound it is still inside (and so for a fixed
    threshold on |r|)."""
    from nsomo_cosim.detection import fixed_indicator, indicator

    lower, upper = np.array([-2.0, -1.0]), np.array([3.0, 1.0])
    r = np.array([[3.0, 1.0], [-2.0, -1.0], [np.nextafter(3.0, 4.0), np.nextafter(-1.0, -2.0)]])
    np.testing.assert_array_equal(indicator(r, lower, upper), [[False, False], [False, False], [True, True]])
    th = np.array([2.0, 1.0])
    r2 = np.array([[2.0, -1.0], [-np.nextafter(2.0, 3.0), np.nextafter(1.0, 2.0)]])
    np.testing.assert_array_equal(fixed_indicator(r2, th), [[False, False], [True, True]])
