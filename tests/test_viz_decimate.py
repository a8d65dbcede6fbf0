"""viz.decimate.envelope: bins keep every excursion; short series pass unchanged."""

import numpy as np
import pytest

from viz.decimate import envelope


def test_short_series_unchanged():
    t = np.arange(10) * 1_000_000_000
    y = np.sin(np.arange(10.0))
    env = envelope(t, y, max_points=10)
    assert not env.decimated
    np.testing.assert_array_equal(env.mean, y)


def test_spike_survives_in_max_and_mean_is_bin_mean():
    n = 1_000_000
    t = np.arange(n, dtype=np.int64) * 10_000_000  # 100 Hz
    y = np.zeros(n)
    y[123_457] = 50.0  # one sample, thinning by 250 would miss it
    y[500_000:] = 1.0
    env = envelope(t, y, max_points=4000)
    assert env.decimated and env.t.size == 4000
    assert env.hi.max() == 50.0 and env.lo.min() == 0.0
    # the bin holding the spike: mean is its share of the bin
    k = int(np.argmax(env.hi))
    assert env.mean[k] == pytest.approx(50.0 / 250.0)
    assert env.mean[-1] == 1.0 and env.mean[0] == 0.0
    assert np.all(np.diff(env.t) > 0)


def test_nan_samples_and_empty_bins_left_out_2d():
    t = np.r_[np.arange(1000.0), np.arange(5000.0, 6000.0)]  # a gap: empty bins
    y = np.c_[np.ones(2000), np.arange(2000.0)]
    y[10, 0] = np.nan
    env = envelope(t, y, max_points=100)
    assert env.mean.shape[1] == 2
    assert np.isfinite(env.mean).all()
    assert env.t.size < 100  # the gap's bins are dropped
    assert env.hi[-1, 1] == 1999.0


def test_length_mismatch_said():
    with pytest.raises(ValueError, match="3 times but 2 values"):
        envelope(np.arange(3), np.arange(2.0))


@pytest.mark.parametrize("seed", [3, 8])
def test_by_pieces_is_the_whole_binning_bit_for_bit(seed, monkeypatch):
    """A long series binned piece by piece (each piece ending where a bin ends) gives the whole series' bins:
    the same times, means, minima and maxima, to the bit; with NaNs, a gap (empty bins) and 2-D values."""
    import viz.decimate as D

    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.integers(5_000_000, 15_000_000, 60_000)).astype(np.int64)  # jittered 100 Hz, ns
    t[30_000:] += 3_600 * 10**9                                                    # an hour without data
    y = np.c_[rng.normal(0.0, 1.0, t.size), np.cumsum(rng.normal(0.0, 0.1, t.size))]
    y[rng.integers(0, t.size, 300), 0] = np.nan
    for values in (y, y[:, 1]):
        for points in (4000, 997, 1):
            whole = envelope(t, values, points)
            for rows in (7, 1_000, 33_333):
                monkeypatch.setattr(D, "PIECE_ROWS", rows)
                part = envelope(t, values, points)
                monkeypatch.undo()
                assert part.decimated and whole.decimated
                for a, b in zip(whole[:4], part[:4]):
                    assert a.shape == b.shape and a.dtype == b.dtype
                    assert np.array_equal(a.view(np.uint8), b.view(np.uint8))
