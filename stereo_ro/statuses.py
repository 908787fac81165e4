"""Every status a result can have: the one table (docs/README.md shows it to users).

Each status says whether the pose can be used as it is (the command line exits 0, else
:attr:`stereo_ro.errors.ExitCode.ESTIMATE_FAILED`, 3), whether a rig's pooled solve takes the
pair's inliers (they are matches the geometry explains, even where this pair alone does not
determine the pose; :mod:`stereo_ro.rig`'s chi-square test guards the pooled pose), and what it
means. The robust estimator gives the first group; the pipeline, a rig and a sequence add the
statuses of runs that never reached an estimate or that summarise many.
"""

from .errors import ExitCode

__all__ = ["STATUS_TABLE", "ESTIMATOR_STATUSES", "USABLE_STATUSES", "POOLABLE_STATUSES", "exit_code_for_status"]

# name: (usable, poolable, meaning)
ESTIMATOR_TABLE = {
    "ok": (True, True, "the pose is determined: no rule below applies"),
    "near_planar": (True, True, "usable; a homography explains the inliers almost as well: the pose rests on "
                                "the scene's relief"),
    "pure_rotation": (False, False, "the F test does not reject a rotation alone (no baseline) at its "
                                    "ROTATION_TEST_LEVEL point: R of the rotation-only fit, t = NaN"),
    "ambiguous": (False, True, "another physical minimum, outside the answer's 95 % confidence region and 2 of "
                               "its sigmas, has a deviance within AMBIGUITY_CHI2 (chi-square 95 % point, 5 dof): "
                               "competing_minima lists them"),
    "low_parallax": (False, True, "the baseline direction is not determined: its 1-sigma error exceeds "
                                  "BASELINE_SIGMA_MAX_DEG"),
    "ambiguous_twisted_pair": (False, False, "cheirality hardly separates the members of the answer's family "
                                             "(CHEIRALITY_MARGIN)"),
    "too_few_inliers": (False, False, "fewer than MIN_INLIERS inliers, or no pose at all"),
}
RUN_TABLE = {
    "too_few_matches": (False, False, "valid images with fewer than 5 matches (no features, no shared texture)"),
    "identical_views": (False, False, "95 % of the matches move at most 0.5 px: one view twice, no baseline"),
    "failed": (False, False, "a rig with no usable pair: nothing to pool"),
    "degenerate_pairs": (False, False, "a sequence some of whose frame pairs are not usable (sequence.csv)"),
}
STATUS_TABLE = {**ESTIMATOR_TABLE, **RUN_TABLE}
ESTIMATOR_STATUSES = tuple(ESTIMATOR_TABLE)
USABLE_STATUSES = tuple(k for k, (usable, _, _) in STATUS_TABLE.items() if usable)
POOLABLE_STATUSES = tuple(k for k, (_, pool, _) in STATUS_TABLE.items() if pool)


def exit_code_for_status(status):
    """The :class:`~stereo_ro.errors.ExitCode` of a finished run whose result has ``status``.

    A status not in the table (a new one not yet entered) is a failed estimate: exit 3, never 0
    by accident.
    """
    entry = STATUS_TABLE.get(status)
    return ExitCode.OK if entry is not None and entry[0] else ExitCode.ESTIMATE_FAILED
