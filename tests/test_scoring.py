"""The standard detection metrics against a labelled series scored by hand (DESIGN.md's definitions)."""

import numpy as np
import pytest

from nsomo_cosim.scoring import detection_scores, detection_scores_with_grace, runs

H = 0.01
T = np.arange(20) * H
#              0  1  2  3  4  5  6  7  8  9 10 11 12 13 14 15 16 17 18 19
LABEL = np.array([1, 1, 0, 0, 1, 1, 1, 0, 0, 0, 1, 1, 0, 0, 0, 0, 1, 1, 0, 0])
FLAGS = np.array([0, 1, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 1], bool)


def test_runs():
    np.testing.assert_array_equal(runs(LABEL.astype(bool)), [[0, 2], [4, 7], [10, 12], [16, 18]])
    assert runs(np.zeros(5, bool)).shape == (0, 2)
    np.testing.assert_array_equal(runs(np.ones(3, bool)), [[0, 3]])


def test_hand_scored_log():
    """Events [0,2) [4,7) [10,12) [16,18). The first is detected but its onset is the log's first sample
    (no delay); the second is detected 2 samples after onset (20 ms); the last two are missed. Flagged
    label-0 samples: 7 (touching the second event), 13-14, 19: 4 samples of 11, 3 events, 1 touching."""
    s = detection_scores(T, FLAGS, LABEL)
    assert s["variant"] == "standard"
    assert (s["events"], s["detected"], s["missed"], s["delays_observed"]) == (4, 2, 2, 3)
    assert s["delay_ms"] == pytest.approx([20.0])
    assert s["median_delay_ms"] == pytest.approx(20.0) and s["max_delay_ms"] == pytest.approx(20.0)
    assert s["mean_delay_ms"] == pytest.approx(20.0)
    assert (s["false_alarm_samples"], s["label0_samples"]) == (4, 11)
    assert s["false_alarm_fraction"] == pytest.approx(4 / 11)
    assert (s["false_alarm_events"], s["false_alarm_events_touching_label"]) == (3, 1)
    assert s["flagged_samples"] == 6


def test_per_joint_flags_count_any_joint():
    f2 = np.zeros((20, 3), bool)
    f2[FLAGS, 2] = True
    assert detection_scores(T, f2, LABEL) == detection_scores(T, FLAGS, LABEL)


def test_flag_everything_and_flag_nothing():
    s = detection_scores(T, np.ones(20, bool), LABEL)
    assert (s["detected"], s["missed"]) == (4, 0)
    assert s["delay_ms"] == [0.0, 0.0, 0.0] and s["median_delay_ms"] == 0.0
    assert s["false_alarm_fraction"] == 1.0 and s["false_alarm_samples"] == 11
    assert (s["false_alarm_events"], s["false_alarm_events_touching_label"]) == (4, 4)
    s = detection_scores(T, np.zeros(20, bool), LABEL)
    assert (s["detected"], s["missed"], s["false_alarm_samples"], s["false_alarm_events"]) == (0, 4, 0, 0)
    assert s["false_alarm_fraction"] == 0.0 and s["delay_ms"] == [] and np.isnan(s["median_delay_ms"])


def test_unlabelled_log_has_no_events_and_counts_every_flag():
    s = detection_scores(T, FLAGS, np.zeros(20))
    assert s["events"] == 0 and s["false_alarm_samples"] == 6 and s["false_alarm_fraction"] == pytest.approx(0.3)


def test_grace_variant_is_named_and_more_lenient():
    g = detection_scores_with_grace(T, FLAGS, LABEL, grace_s=0.015)
    assert "lenient" in g["variant"]
    # sample 7 lies 10 ms after the second event's last sample: inside the grace window, no longer a false alarm
    assert g["false_alarm_samples"] == 3 and g["false_alarm_events"] == 2 and g["events"] == 4
    # a flag 10 ms after the third event (sample 12) now detects it late, 20 ms after its onset
    late = FLAGS.copy()
    late[12] = True
    g = detection_scores_with_grace(T, late, LABEL, grace_s=0.015)
    assert g["detected"] == 3 and g["delay_ms"] == pytest.approx([20.0, 20.0])
    # with 25 ms the flag at 19 (20 ms after the last event's end) detects the last event too, 30 ms after onset
    g = detection_scores_with_grace(T, late, LABEL, grace_s=0.025)
    assert g["detected"] == 4 and sorted(g["delay_ms"]) == pytest.approx([20.0, 20.0, 30.0])
    assert g["false_alarm_samples"] == 1  # only 14: 7, 13 and 19 fall inside grace windows
    assert detection_scores_with_grace(T, FLAGS, LABEL, 0.0) | {"variant": "standard"} == detection_scores(
        T, FLAGS, LABEL)


@pytest.mark.parametrize("t, flags, label, match", [
    (T, FLAGS[:-1], LABEL, "one sample each"),
    (T, FLAGS, LABEL * 2, "only 0 and 1"),
])
def test_bad_inputs(t, flags, label, match):
    with pytest.raises(ValueError, match=match):
        detection_scores(t, flags, label)


def test_describe_delay_says_when_nothing_was_detected():
    from nsomo_cosim.scoring import describe_delay

    assert describe_delay(15.0, 40.0) == "delay median 15 / max 40 ms"
    assert describe_delay(15.04, 40.0, 1) == "delay median 15.0 / max 40.0 ms"
    s = detection_scores(np.arange(10) * 0.01, np.zeros(10, bool), np.r_[np.zeros(5), np.ones(5)].astype(bool))
    assert describe_delay(s["median_delay_ms"], s["max_delay_ms"]) == "no delay (nothing detected)"


def test_false_alarm_events_touch_a_label_on_either_side():
    """A false-alarm run that ends right where a label starts, or starts right where one ends, touches it; one
    with a label-0 sample between does not (the boundary samples decide)."""
    from nsomo_cosim.scoring import detection_scores

    lab = np.zeros(16, bool)
    lab[5:7] = True
    f = np.zeros(16, bool)
    f[2:5] = True   # ends at 4, the label starts at 5: touches (lab[b] with b = 5)
    f[7:9] = True   # starts at 7, the label ended at 6: touches (lab[a - 1])
    f[11:13] = True  # alone
    f[14] = True    # alone, one label-0 sample after a flag-free gap
    d = detection_scores(np.arange(16) * 0.01, f, lab)
    assert d["false_alarm_events"] == 4 and d["false_alarm_events_touching_label"] == 2
    f2 = np.zeros(16, bool)
    f2[1:4] = True  # ends at 3: sample 4 (label 0) lies between it and the label
    assert detection_scores(np.arange(16) * 0.01, f2, lab)["false_alarm_events_touching_label"] == 0

