"""locbench.simulation: simulated tables whose truth is known, and the rule checked on them."""

import dataclasses

import numpy as np
import pytest

from locbench import simulation
from locbench.simulation import Conditions

# training noise far above the medians' query noise; fewer replicates than the tables'
LARGE = Conditions(seed_sigma_m=1.0, resamples=400)


def test_simulated_cells_have_their_offsets_correlated_frames_and_a_fixed_stream():
    c = dataclasses.replace(Conditions(), sequences=4, frames=400, seed_sigma_m=0.0)
    a, b, labels = simulation.simulate_pair(c, (2, 3), 0.5, np.random.default_rng(0))
    assert a.shape == (2, 1600) and b.shape == (3, 1600) and len(labels) == 1600
    assert labels[0] == "s0" and labels[-1] == "s3" and (a > c.median_m).all()
    z = np.log((a - c.median_m) / c.scale_m) / c.sigma
    walks = z.reshape(2, 4, 400)
    lag1 = np.mean([np.corrcoef(w[:-1], w[1:])[0, 1] for w in walks.reshape(8, 400)])
    assert lag1 == pytest.approx(0.9, abs=0.03) and np.std(z) == pytest.approx(1.0, abs=0.1)
    # b is worse by the shift on every query, beside the noise
    assert np.median(b) - np.median(a) == pytest.approx(0.5, abs=0.15)
    again = simulation.simulate_pair(c, (2, 3), 0.5, np.random.default_rng(0))
    assert np.array_equal(again[0], a) and np.array_equal(again[1], b)
    offsets = simulation.simulate_pair(LARGE, (40, 1), 0.0, np.random.default_rng(1))[0]
    assert np.std(np.median(offsets, axis=1)) == pytest.approx(1.0, rel=0.3)


def test_under_large_training_noise_todays_rule_separates_equal_cells_the_new_one_not():
    got = simulation.false_separation(LARGE, 3, 40, seed=0)
    assert got.today.rate > 0.5  # the seeds' medians entered as measured
    assert got.new.rate <= 0.125  # 5 % expected: at most 5 of 40 tables
    assert got == simulation.false_separation(LARGE, 3, 40, seed=0)  # deterministic
    assert got.today.n == 40 and got.new.stderr == pytest.approx(
        np.sqrt(got.new.rate * (1 - got.new.rate) / 40)
    )
    one = simulation.false_separation(LARGE, 1, 20, seed=0)
    assert one.today.rate > 0.5 and one.new.rate > 0.5  # one seed cannot see sigma_s


def test_the_new_rule_still_finds_a_large_difference():
    assert simulation.power(LARGE, 5, 4.0, 20, seed=0).power.rate >= 0.8
    assert simulation.power(LARGE, 3, 0.0, 20, seed=0).power.rate <= 0.15


def test_holm_controls_a_null_family():
    fam = simulation.family_rate(LARGE, 3, 8, 4, seed=0)
    assert fam.with_holm.rate <= fam.without_holm.rate and fam.comparisons == 8


def test_seeds_for_power_reads_the_table_at_the_ratio_below(tmp_path):
    rate = simulation.Rate
    rows = [simulation.Power(r, n, rate(p, 0.01, 500))
            for r, n, p in [(1.0, 3, 0.2), (1.0, 8, 0.5), (2.0, 3, 0.6), (2.0, 8, 0.9),
                            (4.0, 3, 0.95), (4.0, 8, 1.0)]]  # fmt: skip
    path = tmp_path / "power.csv"
    simulation.write_power_table(rows, path)
    assert simulation.read_power_table(path) == rows
    assert simulation.seeds_for_power(1.0, 4.5, path=path) == 3
    assert simulation.seeds_for_power(1.0, 3.9, path=path) == 8  # read at ratio 2
    assert simulation.seeds_for_power(0.5, -1.0, path=path) == 8  # |difference| / spread
    assert simulation.seeds_for_power(1.0, 1.5, path=path) is None  # ratio 1: none reach 80 %
    assert simulation.seeds_for_power(1.0, 0.5, path=path) is None  # below the table
    assert simulation.seeds_for_power(1.0, 1.5, power=0.5, path=path) == 8
    assert simulation.seeds_for_power(0.0, 0.1, path=path) == 3  # no spread: any difference
    assert simulation.seeds_for_power(float("nan"), 1.0, path=path) is None


def test_the_committed_power_table_covers_the_benchmarks_grid():
    rows = simulation.read_power_table()
    assert {r.ratio for r in rows} >= {1.0, 2.0, 4.0} and all(r.power.n >= 500 for r in rows)
    assert simulation.seeds_for_power(1.0, 4.0) is not None


def test_one_seed_at_rho_0_9_is_separated_at_most_at_the_target_rate():
    """Two one-seed cells of one distribution, 3 walks of 67 frames at rho = 0.9, no
    training noise: the rule (blocks chosen from the data) separates them at most 6% of
    the time (here at most 6 of 60 tables, for Monte Carlo noise); the former fixed blocks
    of 10 frames did about a quarter of the time."""
    c = Conditions(rho=0.9, resamples=300)
    found = simulation.one_seed(c, 60, seed=0)
    assert found.false.rate <= 0.10, found
    assert found.false_former.rate >= 0.15, found  # the case the rule is for
    assert found.power.rate > found.false.rate  # it still sees a difference of 2 sd
    assert found.query_sd_m > 0 and found.false.n == 60
