"""bench/tracking_harness.py analysis: ground truth against the reference, pairing stamps, the stop cut."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

from tracking_harness import Recording, distinct_truth, node_run, sample_lags, tracker_reference  # noqa: E402

START_NS = 1_800_000_000_000_000_000
FRAME_NS = 17_708_333          # one frame at 9600 baud


def test_repeated_snapshots_count_once_and_sort():
    stamps, positions = distinct_truth([(30, 0.3), (10, 0.1), (10, 0.1), (20, 0.2)])
    assert stamps.tolist() == [10, 20, 30] and positions.tolist() == [0.1, 0.2, 0.3]


def test_sample_lag_is_measured_from_the_latest_snapshot_at_or_before_it():
    truth = np.array([0, FRAME_NS, 2 * FRAME_NS], dtype=np.int64)
    lags = sample_lags([FRAME_NS + 1_000_000, 2 * FRAME_NS, 2 * FRAME_NS + 9_000_000, -5], truth)
    assert lags == pytest.approx([1e-3, 0.0, 9e-3])   # the sample before any snapshot is left out


def test_a_truth_on_the_reference_has_no_error_and_the_shutdown_is_cut_off():
    reference = tracker_reference({})
    stamps = START_NS + np.arange(-20, 400) * FRAME_NS
    t = (stamps - START_NS) * 1e-9
    x = np.asarray(reference.sample(t)[0], float)
    end_ns = int(stamps[300])
    x[300:] = 0.0                  # vented after the stop: not tracking any more
    truth = [(int(s), float(v)) for s, v in zip(stamps, x)]
    truth += truth[:50]            # virtual_pic publishes a snapshot more than once
    setpoints = [(int(s), int(s) + 2_000_000) for s in stamps[stamps >= START_NS]]
    run = node_run(Recording(START_NS, truth, setpoints, [], end_ns), reference)
    assert run.t[0] == 0.0 and run.t[-1] == pytest.approx(279 * FRAME_NS * 1e-9)
    assert run.samples == 420
    assert run.rms_error(1.0) < 1e-12
    assert run.latency == pytest.approx(np.full(len(run.latency), 2e-3))
    assert len(run.latency) == 300 - 20 - int(np.ceil(1e9 / FRAME_NS))   # settled and before the stop
    late = node_run(Recording(START_NS - 10_000_000, truth, setpoints, [], end_ns), reference)
    assert late.rms_error(1.0) > 1e-4   # a reference start 10 ms off is an error of ~0.4 mm RMS
