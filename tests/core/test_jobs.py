"""The shared job loop's chunking (:func:`core.jobs.tapered_ranges`)."""
import numpy as np
def test_tapered_ranges_cover_everything_once_and_finish_fine():
    from core.jobs import tapered_ranges

    for count, per, workers in [(0, 10, 2), (5, 10, 2), (35947, 512, 2), (1000, 7, 4), (64, 1, 2)]:
        r = tapered_ranges(count, per, workers)
        got = np.concatenate([np.arange(a, b) for a, b in r]) if r else np.zeros(0, int)
        assert np.array_equal(got, np.arange(count))
        sizes = [b - a for a, b in r]
        assert max(sizes, default=0) <= max(per, 1)
    r = tapered_ranges(35947, 512, 2)
    assert [b - a for a, b in r][:60] == [512] * 60          # the bulk at full size
    assert sum(b - a for a, b in r[-8:]) <= 2 * 2 * 512 and max(b - a for a, b in r[-8:]) == 128
