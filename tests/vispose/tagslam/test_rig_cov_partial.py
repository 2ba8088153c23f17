"""A variable whose marginal GTSAM cannot give costs its own covariance, counted and named in the
report, not every covariance of the solve (an IndexError used to skip them all)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


def _graph():
    """Two tags and two stamps tied by relative poses, one tag held by a prior: a tiny solved graph."""
    import gtsam
    from gtsam.symbol_shorthand import P, X

    g = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)
    g.add(gtsam.PriorFactorPose3(P(0), gtsam.Pose3(), noise))
    step = gtsam.Pose3(gtsam.Rot3(), gtsam.Point3(0.5, 0.0, 0.0))
    for a, b in ((P(0), X(0)), (P(0), X(1)), (X(0), P(1)), (X(1), P(1))):
        g.add(gtsam.BetweenFactorPose3(a, b, step, noise))
    values = gtsam.Values()
    for k in (P(0), P(1), X(0), X(1)):
        values.insert(k, gtsam.Pose3())
    result = gtsam.LevenbergMarquardtOptimizer(g, values).optimize()
    state = SimpleNamespace(
        map_T_tag={0: np.eye(4), 1: np.eye(4)},
        map_T_rig={0: np.eye(4), 1: np.eye(4), 7: np.eye(4)},
        body_T_tag={},
        map_T_moving={},
    )
    out = SimpleNamespace(
        state=state, tag_cov={}, extrinsic_cov={}, rig_cov={}, moving_cov={}, moving_rig_cov={}, covariance_skipped=[]
    )
    return g, result, out


class _FailsOn:
    """A damped solver step (its marginals are asked through it) whose marginal query raises
    IndexError whenever ``bad`` is asked for."""

    active = True

    def __init__(self, bad: int) -> None:
        self.bad = bad

    def marginal_covariances(self, graph, values, keys):
        import gtsam

        if self.bad in keys:
            raise IndexError("invalid key")
        marg = gtsam.Marginals(graph, values)
        return {k: np.asarray(marg.marginalCovariance(k)) for k in keys}


def test_one_failing_key_skips_only_its_own_covariance() -> None:
    from gtsam.symbol_shorthand import P

    from vispose.tagslam.covariance import rig_covariances

    g, result, out = _graph()
    rig_covariances(out, g, result, SimpleNamespace(free={}), _FailsOn(P(1)))
    assert set(out.tag_cov) == {0}  # tag 1's query failed, tag 0 kept its covariance
    assert set(out.rig_cov) == {0, 1}  # the stamps' covariances do not depend on the marginals
    assert np.all(np.linalg.eigvalsh(out.rig_cov[0]) > 0)
    assert any(u.startswith("tag 1 covariance skipped: invalid key") for u in out.covariance_skipped)
    # stamp 7 has a pose but no variable in the graph: counted with its reason
    assert "1 stamp covariances skipped (not in the solved graph): 7" in out.covariance_skipped


def test_no_failure_reports_nothing_but_the_missing_stamp() -> None:
    from vispose.tagslam.covariance import rig_covariances

    g, result, out = _graph()
    rig_covariances(out, g, result, SimpleNamespace(free={}), None)
    assert set(out.tag_cov) == {0, 1} and set(out.rig_cov) == {0, 1}
    assert out.covariance_skipped == ["1 stamp covariances skipped (not in the solved graph): 7"]
