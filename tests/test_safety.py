import numpy as np

from trusbot import RobotGeometry
from trusbot.planning import plan
from trusbot.safety import check_move, insert_holding, insertion_steps


def test_insertion_steps_are_each_allowed_by_the_interlocks():
    current = plan([4.0, -3.0, -190.0]).joints           # needle inserted here
    target = plan([-6.0, 5.0, -205.0]).joints
    steps = insertion_steps(current, target)
    assert [name for name, _ in steps] == ["retract", "align", "insert"]
    assert steps[0][1][7] == steps[1][1][7] == 0.0
    np.testing.assert_array_equal(steps[2][1], target)
    q = current
    for _, nxt in steps:
        check_move(q, nxt, RobotGeometry())
        q = nxt


def test_insert_holding_changes_only_the_needle():
    now = np.arange(8.0)
    q = insert_holding(now, np.full(8, 9.0))
    np.testing.assert_array_equal(q[:6], now[:6])
    np.testing.assert_array_equal(q[6:], [9.0, 9.0])


def _at_delta_limit(excess_counts, res=1.8e-5):
    q = np.zeros(8)
    q[2], q[4] = 1.0, 1.0
    q[3] = 1.0 + np.radians(50.0) + excess_counts * res
    q[5] = 1.0 + np.radians(40.0)
    return q


def test_a_held_joint_may_read_one_count_beyond_its_limit():
    import pytest
    from trusbot.errors import JointLimitError
    res = np.full(8, 1.8e-5)
    q = _at_delta_limit(0.9)
    check_move(q, q, RobotGeometry(), res)                  # holding still
    inserted = q.copy()
    inserted[7] = 30.0
    check_move(q, inserted, RobotGeometry(), res)           # needle-only insert, discs held
    with pytest.raises(JointLimitError, match=r"delta_top_rad = 50.001° .* by 0.001°"):
        check_move(q, q, RobotGeometry())                   # no tolerance without a resolution
    far = _at_delta_limit(2.5)
    with pytest.raises(JointLimitError, match="delta_top_rad"):
        check_move(far, far, RobotGeometry(), res)          # held, but beyond the two counts of a Δ
    start = q.copy()
    start[3] -= 0.01
    with pytest.raises(JointLimitError, match="delta_top_rad"):
        check_move(start, q, RobotGeometry(), res)          # commanded: no tolerance
