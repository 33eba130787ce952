import numpy as np
import pytest

from fglocal import InputError, RangeProblem, StarProblem


def _arrays(n=8):
    rng = np.random.default_rng(0)
    return rng.normal(size=(n, 3)) * 100, rng.normal(size=(n, 3)) * 100, rng.uniform(100, 200, size=n)


def test_problem_is_immutable_and_typed():
    ref, local, rng_m = _arrays()
    problem = RangeProblem(ref, local, rng_m, sigma_m=2.0, agent="a")
    assert problem.num_measurements == 8 and problem.sigma_m.shape == (8,) and problem.sigma_known
    with pytest.raises(ValueError):
        problem.range_m[0] = 1.0  # read-only arrays
    with pytest.raises(AttributeError):
        problem.agent = "b"
    assert problem.subset(np.arange(4)).num_measurements == 4


@pytest.mark.parametrize("change, field", [
    (lambda r, l, d: (r[:5], l, d), "mismatched lengths"),
    (lambda r, l, d: (r, l[:, :2], d), "local_position_m"),
    (lambda r, l, d: (r, l, np.where(np.arange(len(d)) == 2, np.nan, d)), "range_m has a NaN"),
    (lambda r, l, d: (np.where(np.arange(len(d))[:, None] == 1, np.inf, r), l, d), "ref_position_m has a NaN or infinite value at measurement 1"),
    (lambda r, l, d: (r, l, -d), "range_m\\[0\\]"),
    (lambda r, l, d: (r, l, d[:0]), "no measurements"),
    (lambda r, l, d: (r, l, np.array(["a"] * len(d))), "must be numeric"),
])
def test_bad_arrays_name_the_field(change, field):
    with pytest.raises(InputError, match=field):
        RangeProblem(*change(*_arrays()))


def test_bad_sigma_is_refused():
    ref, local, rng_m = _arrays()
    with pytest.raises(InputError, match="sigma_m must be positive"):
        RangeProblem(ref, local, rng_m, sigma_m=0.0)
    with pytest.raises(InputError, match="sigma_m has 3 entries"):
        RangeProblem(ref, local, rng_m, sigma_m=[1.0, 2.0, 3.0])


def test_star_problem_checks_names():
    ref, local, rng_m = _arrays()
    with pytest.raises(InputError, match="no agents"):
        StarProblem({})
    with pytest.raises(InputError, match="expected a RangeProblem named 'b'"):
        StarProblem({"b": RangeProblem(ref, local, rng_m, agent="a")})
