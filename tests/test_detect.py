"""The issue's acceptance run on the simulated Panda (about 65 s): TVDT identified on collision-free runs,
evaluated on runs it never saw. The touched link comes from the plant's contact points, not from the
detector, so the isolation check is independent of it."""




def test_detect_isolates_every_contact_and_raises_no_false_alarm_in_range(tmp_path):
    from analysis.detect import run_detect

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

    from analysis.plotting import envelope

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
