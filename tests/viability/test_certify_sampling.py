"""Near-wall and near-boundary problems of the counterexample loop (vk.viability.certify)."""

import numpy as np
import pytest

from vk.config import VbocSamplingConfig
from vk.viability.certify import clearance, near_wall_problem, perturb_problem
from vk.viability.vboc import sample_problem

R, RP, B_MAX = 0.557, 0.6, 2.0


def test_clearance_is_the_distance_to_the_nearest_eroded_face():
    b = np.array([[-1.0, 1.5, -0.6, 2.0, -1.2, 0.9], [-2.0, 2.0, -2.0, 2.0, -2.0, 2.0]])
    assert clearance(b, R) == pytest.approx([0.6 - R, 2.0 - R])


@pytest.mark.parametrize("seed", range(30))
def test_a_near_wall_problem_is_valid_next_to_one_face_and_heads_into_it(seed):
    rng = np.random.default_rng(seed)
    base = sample_problem(rng, VbocSamplingConfig(), R, RP)
    p = near_wall_problem(rng, base, R, 0.1)
    changed = np.flatnonzero(p.b != base.b)
    assert len(changed) == 1 and clearance(p.b, R)[0] < 0.1
    j = int(changed[0])
    assert abs(p.b[j]) - R < 0.1
    sign = -1.0 if j % 2 == 0 else 1.0
    assert np.sign(p.b[j]) == sign and p.d[j // 2] * sign >= 0  # the velocity points into that face
    assert np.linalg.norm(p.d) == pytest.approx(1.0)
    assert np.all(p.b[0::2] <= -R) and np.all(p.b[1::2] >= R)
    np.testing.assert_array_equal(p.eta0, base.eta0)


@pytest.mark.parametrize("seed", range(30))
def test_a_perturbed_problem_stays_valid_and_near(seed):
    rng = np.random.default_rng(seed)
    base = sample_problem(rng, VbocSamplingConfig(), R, RP)
    z = np.concatenate([base.eta0, base.d, base.b])
    p = perturb_problem(rng, z, 0.05, R, RP, B_MAX)
    assert np.all(p.b[0::2] <= -R) and np.all(p.b[1::2] >= R) and np.all(np.abs(p.b) <= B_MAX)
    assert np.all(np.abs(p.eta0[:2]) <= RP) and np.linalg.norm(p.d) == pytest.approx(1.0)
    assert np.abs(p.b - base.b).max() <= 0.05 + 1e-12 and np.linalg.norm(p.d - base.d) < 0.2
    assert not np.array_equal(p.b, base.b)
