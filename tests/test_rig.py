"""Pooling the pairs of a rig (stereo_ro.rig.pool_pairs)."""

import numpy as np
import pytest

from stereo_ro.errors import InputError
from stereo_ro.geometry import direction_angle, rotation_angle
from stereo_ro.rig import PairObservations, pool_pairs
from stereo_ro.scene import make_scene
from stereo_ro.solver import relative_orientation

SIGMA = 0.5


def rig_pairs(n_pairs=4, n=80, seed=0, kind="general"):
    """``n_pairs`` pairs of one rig: the rays of one scene split into pairs."""
    s = make_scene(kind, n=n_pairs * n, sigma_px=SIGMA, rng=seed)
    chunks = np.split(np.arange(n_pairs * n), n_pairs)
    obs = [PairObservations(f"p{k}", s.rays_left[c], s.rays_right[c], s.ray_jacobian_left[c],
                            s.ray_jacobian_right[c], SIGMA) for k, c in enumerate(chunks)]
    return s, obs


def test_pooled_equals_one_solve_on_all_rays():
    s, obs = rig_pairs()
    pooled = pool_pairs(obs, rng=0)
    direct = relative_orientation(s.rays_left, s.rays_right, sigma_left=SIGMA, sigma_right=SIGMA,
                                  ray_jacobian_left=s.ray_jacobian_left, ray_jacobian_right=s.ray_jacobian_right,
                                  rng=0)
    assert pooled.flagged == [] and pooled.rays == 320
    assert rotation_angle(pooled.solution.R, direct.R) < 1e-9
    # within a few predicted sigmas of the truth
    assert np.rad2deg(rotation_angle(pooled.solution.R, s.R_right_from_left)) < 4 * pooled.solution.rotation_sigma_deg
    assert np.rad2deg(direction_angle(pooled.solution.t, s.t_right_from_left)) < 4 * pooled.solution.baseline_sigma_deg


def test_pooling_beats_single_pairs_by_about_sqrt_n():
    """The pooled uncertainty shrinks like 1 / sqrt(pairs) (same geometry per pair)."""
    s, obs = rig_pairs(n_pairs=4)
    pooled = pool_pairs(obs, rng=0)
    single = pool_pairs(obs[:1], rng=0)
    ratio = single.solution.rotation_sigma_deg / pooled.solution.rotation_sigma_deg
    assert 1.5 < ratio < 2.7  # sqrt(4) = 2; each chunk sees a slightly different part of the scene


def test_a_pair_from_another_rig_is_flagged():
    s, obs = rig_pairs(n_pairs=4)
    other = make_scene("general", n=80, sigma_px=SIGMA, rng=99)  # a different R, t
    assert np.rad2deg(rotation_angle(other.R_right_from_left, s.R_right_from_left)) > 5
    obs[2] = PairObservations("p2", other.rays_left, other.rays_right, other.ray_jacobian_left,
                              other.ray_jacobian_right, SIGMA, other.R_right_from_left, other.t_right_from_left)
    pooled = pool_pairs(obs, rng=0)
    assert [f["name"] for f in pooled.flagged] == ["p2"]
    assert pooled.used == ["p0", "p1", "p3"]
    assert pooled.flagged[0]["rotation_deg"] > 5 and "delta chi-square" in pooled.flagged[0]["reason"]
    assert np.rad2deg(rotation_angle(pooled.solution.R, s.R_right_from_left)) < 4 * pooled.solution.rotation_sigma_deg


def test_consistent_pairs_pass_the_test_at_its_rate():
    """delta chi-square of consistent pairs follows chi-square(5): few flags at p = 0.999."""
    stats = []
    for seed in range(6):
        _, obs = rig_pairs(n_pairs=4, seed=seed)
        pooled = pool_pairs(obs, rng=0)
        assert pooled.flagged == []
        stats += [p["delta_chi2"] for p in pooled.pairs]
    # chi-square(5) has mean 5; pooling removes some of it (the pair is part of the fit): 5 * 3/4
    assert 2.0 < np.mean(stats) < 6.5


def test_a_pair_with_wrong_noise_scale_is_flagged_only_if_it_disagrees():
    _, obs = rig_pairs(n_pairs=3)
    obs[1].sigma_px = SIGMA * 3  # overstated noise: less weight, never flagged for it
    assert pool_pairs(obs, rng=0).flagged == []


def test_never_more_than_the_allowed_fraction_flagged():
    obs = []
    for k in range(4):  # four different rigs: every pair disagrees with the others
        s = make_scene("general", n=60, sigma_px=SIGMA, rng=10 + k)
        obs.append(PairObservations(f"p{k}", s.rays_left, s.rays_right, s.ray_jacobian_left, s.ray_jacobian_right,
                                    SIGMA))
    pooled = pool_pairs(obs, rng=0, max_flagged_fraction=0.5)
    assert len(pooled.flagged) == 2 and len(pooled.used) == 2


@pytest.mark.parametrize("make, message", [
    (lambda obs: [], "no pairs to pool"),
    (lambda obs: [obs[0], obs[0]], "names must be unique"),
    (lambda obs: ["x"], "expected PairObservations"),
])
def test_bad_input(make, message):
    _, obs = rig_pairs(n_pairs=2)
    with pytest.raises(InputError, match=message):
        pool_pairs(make(obs))


def test_observation_checks():
    s, _ = rig_pairs(n_pairs=1, n=10)
    with pytest.raises(InputError, match=r"p: jacobian_left: expected shape \(10, 3, 2\)"):
        PairObservations("p", s.rays_left, s.rays_right, s.ray_jacobian_left[:5], s.ray_jacobian_right, 1.0)
    bad = s.rays_left.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="rays_left: contains NaN"):
        PairObservations("p", bad, s.rays_right, s.ray_jacobian_left, s.ray_jacobian_right, 1.0)
    with pytest.raises(InputError, match="sigma_px: expected a positive number"):
        PairObservations("p", s.rays_left, s.rays_right, s.ray_jacobian_left, s.ray_jacobian_right, 0.0)
    with pytest.raises(InputError, match="4 inlier rays in all"):
        pool_pairs([PairObservations("p", s.rays_left[:4], s.rays_right[:4], s.ray_jacobian_left[:4],
                                     s.ray_jacobian_right[:4], 1.0)])


def test_a_round_leaves_out_the_worst_alone_when_pairs_are_few():
    """Six pairs, one of another rig with five times the rays: its pull makes good pairs fail too
    (swamping). Left out alone (one pair a round below ~100 pairs), it is the only one flagged; all
    beyond the threshold at once would also leave out p3 (tested against a pose it is no longer in)."""
    s = make_scene("general", n=6 * 80, sigma_px=SIGMA, rng=2)
    chunks = np.split(np.arange(6 * 80), 6)
    obs = [PairObservations(f"p{k}", s.rays_left[c], s.rays_right[c], s.ray_jacobian_left[c],
                            s.ray_jacobian_right[c], SIGMA) for k, c in enumerate(chunks)]
    bad = make_scene("general", n=400, sigma_px=SIGMA, rng=1002)
    obs[0] = PairObservations("p0", bad.rays_left, bad.rays_right, bad.ray_jacobian_left, bad.ray_jacobian_right,
                              SIGMA)
    pooled = pool_pairs(obs, rng=0)
    first = {p["name"]: p for p in pool_pairs(obs, rng=0, max_flagged_fraction=0).pairs}  # the first pose's tests
    assert sum(p["delta_chi2"] > pooled.threshold for p in first.values()) >= 3  # swamped at the first pose
    assert [f["name"] for f in pooled.flagged] == ["p0"] and pooled.info["rounds"] == 2


def test_many_pairs_leave_out_every_bad_pair_in_one_round():
    """400 pairs of 30 rays, three of another rig: one flagging round (each pair holds 0.25% of the
    rays, ROUND_RAYS_FRACTION 1%), not three; the reduction's rounds are the same."""
    from stereo_ro.reduction import MemorySource, pool_by_reduction

    s, obs = rig_pairs(n_pairs=400, n=30, seed=5)
    bad = make_scene("general", n=90, sigma_px=SIGMA, rng=77)
    for j, k in enumerate((5, 150, 333)):
        c = slice(30 * j, 30 * (j + 1))
        obs[k] = PairObservations(f"p{k}", bad.rays_left[c], bad.rays_right[c], bad.ray_jacobian_left[c],
                                  bad.ray_jacobian_right[c], SIGMA)
    pooled = pool_pairs(obs, rng=0)
    assert {"p5", "p150", "p333"} <= {f["name"] for f in pooled.flagged}
    assert pooled.info["rounds"] == 2  # the round that leaves them out, and the one that finds no more
    assert all(p["delta_chi2"] <= pooled.threshold for p in pooled.pairs if p["used"])
    assert all(p["delta_chi2"] > pooled.threshold for p in pooled.pairs if not p["used"])
    start = (pooled.solution.R, pooled.solution.t)  # every pair's own pose is not needed for the rounds
    red = pool_by_reduction(MemorySource(obs), [o.name for o in obs], [30] * 400, [SIGMA] * 400, [start] * 400)
    assert red.used == pooled.used and red.info["rounds"] == pooled.info["rounds"]
