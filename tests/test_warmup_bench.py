"""The perturbations `bench/warmup.py` runs and the summary it closes with."""
import numpy as np
import pytest

from bench.warmup import PERTURBATIONS, Perturbation, summary
from fgslam.data import parse_frame_range


def test_twenty_distinct_perturbations_span_noise_offset_and_subsampling():
    assert len(PERTURBATIONS) == 20 and len({p.name for p in PERTURBATIONS}) == 20
    assert {p.sigma > 0 for p in PERTURBATIONS} == {True, False}
    assert any(p.start > 0 for p in PERTURBATIONS) and any(p.step > 1 for p in PERTURBATIONS)
    assert any(p.sigma > 0 and p.start > 0 and p.step > 1 for p in PERTURBATIONS)


def test_frame_selection_is_the_start_and_step():
    assert Perturbation().frames is None and Perturbation(sigma=2).frames is None
    selected = parse_frame_range(Perturbation(start=5, step=3).frames, 20, "scene")
    np.testing.assert_array_equal(selected, [5, 8, 11, 14, 17])
    assert Perturbation(sigma=2, start=7, step=2).name == "noise 2 + start 7 + every 2"


def test_summary_names_the_worst_run_and_its_ratio_to_the_median():
    rows = [{"perturbation": name, "ate_cm": e} for name, e in (("a", 1.0), ("b", 3.0), ("c", 2.0))]
    s = summary(rows)
    assert s["median_ate_cm"] == 2.0 and s["worst_ate_cm"] == 3.0 and s["worst"] == "b"
    assert s["worst_over_median"] == pytest.approx(1.5)
