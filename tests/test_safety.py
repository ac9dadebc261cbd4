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
