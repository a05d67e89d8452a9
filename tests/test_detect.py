"""The acceptance run on the simulated Panda (about 20 s): TVDT identified on collision-free runs,
evaluated on runs it never saw. The touched link comes from the plant's contact points, not from the
detector, so the isolation check is independent of it."""

import pytest


@pytest.mark.slow
def test_detect_isolates_every_contact_and_raises_no_false_alarm_in_range(tmp_path):
    from nsomo_cosim.analysis.detect import run_detect

    results, _ = run_detect(tmp_path / "detect")
    for o, r in results.items():
        free = r["tvdt"]["free"]
        inside = [k for k in free if not k.startswith("outside:")]
        assert len(inside) >= 5
        assert all(free[k]["alarm_events"] == 0 for k in inside), (o, free)
        for name, dm in r["tvdt"]["collision"].items():
            assert dm["detected"] == dm["events"] > 0, (o, name)
            for ev in dm["event_isolation"]:
                assert ev["isolated"] == ev["touched"], (o, name, ev)
    for f in ("metrics.json", "table.md", "report.md", "roc.png"):
        assert (tmp_path / "detect" / f).is_file()


def test_plot_envelope_keeps_every_peak_and_thins_long_lines():
    import numpy as np

    from nsomo_cosim.analysis.plotting import envelope

    rng = np.random.default_rng(0)
    t = np.arange(100_000) * 1e-3
    y = rng.normal(0, 1, t.size)
    y[[12_345, 77_777]] = [40.0, -35.0]  # single-sample spikes
    te, ye = envelope(t, y)
    assert te.size <= 2 * 1500 + 100 and np.all(np.diff(te) > 0)
    assert ye.max() == 40.0 and ye.min() == -35.0 and {12.345, 77.777} <= set(np.round(te[np.abs(ye) > 30], 3))
    assert np.all(np.isin(te, t))  # samples of the series, never interpolated
    short = envelope(t[:100], y[:100])
    assert short[0].size == 100


def test_band_envelope_contains_every_samples_band():
    """Each sample's band [lo, hi] lies inside the thinned band drawn over its time (the band's per-bin extremes,
    a closed form checked sample by sample), and the label runs it shades are found exactly."""
    import numpy as np

    from nsomo_cosim.analysis.plotting import band_envelope, thin_band
    from nsomo_cosim.scoring import runs

    rng = np.random.default_rng(1)
    t = np.arange(50_001) * 1e-3
    lo = rng.normal(-2, 0.5, t.size)
    hi = lo + rng.uniform(0.1, 3, t.size)
    tb, lb, hb = band_envelope(t, lo, hi, bins=700)
    assert tb.size == 1400 and np.all(np.diff(tb) >= 0)
    k = np.searchsorted(tb[1::2], t)  # the bin of each sample: the first bin whose end is at or after it
    assert np.all(lb[2 * k] <= lo) and np.all(hb[2 * k] >= hi)
    assert lb.min() == lo.min() and hb.max() == hi.max()
    tt, L, H = thin_band(t, np.c_[lo, lo - 1], np.c_[hi, hi + 1], bins=700)
    np.testing.assert_array_equal(L[:, 1], lb - 1)
    mask = np.zeros(20, bool)
    mask[[0, 1, 5, 9, 10, 11, 19]] = True
    assert runs(mask).tolist() == [[0, 2], [5, 6], [9, 12], [19, 20]]  # the label spans plot_detection shades
