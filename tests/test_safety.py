import ast
from pathlib import Path

import numpy as np

import trusbot
from trusbot import RobotGeometry
from trusbot.errors import ShapeError
from trusbot.planning import plan
from trusbot.safety import check_move, insert_holding, insertion_steps, retracted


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


# ---------------------------------------------------------------- readings are checked (issue 19)
import math  # noqa: E402

import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from trusbot.errors import InterlockError, JointLimitError, ReadingFault  # noqa: E402
from trusbot.safety import RETRACTED_BELOW_MM, check_reading, needle_inserted  # noqa: E402

_HOME = np.array([0.0, 0.0, 1.2217, 1.9199, 1.2217, 1.9199, 0.0, 0.0])


@pytest.mark.parametrize("s, inserted", [(0.0, False), (1e-7, False), (-RETRACTED_BELOW_MM, False),
                                          (0.001, True), (30.0, True), (-0.5, True), (-30.0, True),
                                          (math.nan, True), (math.inf, True), (-math.inf, True)])
def test_needle_inserted_counts_every_unknown_position_as_inserted(s, inserted):
    q = _HOME.copy()
    q[7] = s
    assert needle_inserted(q) is inserted
    assert needle_inserted(np.stack([q, _HOME])).tolist() == [inserted, False]  # batch (2,)


@settings(max_examples=300, deadline=None)
@given(position=st.integers(0, 15), bad=st.sampled_from([math.nan, math.inf, -math.inf]),
       needle_in=st.booleans())
def test_check_move_fails_closed_on_every_non_finite_number(position, bad, needle_in):
    """A NaN or infinity anywhere in either argument refuses the move (before: max(nan, x) let a
    positioner move pass with the needle really in)."""
    current = _HOME.copy()
    current[7] = 30.0 if needle_in else 0.0
    target = current.copy()
    target[2:4] += 0.05  # a positioner move
    (current if position < 8 else target)[position % 8] = bad
    for resolution in (None, np.full(8, 1e-5)):
        with pytest.raises((InterlockError, JointLimitError)):
            check_move(current, target, RobotGeometry(), resolution)


def test_a_negative_needle_reading_holds_the_positioner():
    current = _HOME.copy()
    current[7] = -30.0  # really 30 mm in, read negative
    target = current.copy()
    target[2:4] += 0.05
    target[7] = 0.0
    with pytest.raises(InterlockError, match="behind its retracted end stop"):
        check_move(current, target, RobotGeometry())


@pytest.mark.parametrize("axis, value, match", [
    (7, math.nan, r"needle_insertion_mm = nan: not a number"),
    (2, math.inf, r"theta_t1_rad = inf"),
    (7, -30.0, r"needle_insertion_mm = -30 mm, not a position.* \[-0.01, 105\] mm"),
    (7, 1e9, r"needle_insertion_mm = 1e\+09 mm"),
    (1, -70.0, r"probe_translation_mm = -70 mm.* \[-57.5, 107.5\] mm"),
    (3, 1.2217 + math.radians(60), r"delta_top_rad = 60°.* \[29, 51\]°"),
    ((4, 5), 7.0, r"theta_b1_rad = 401.1°"),  # both discs a turn on: Δ as it was
])
def test_check_reading_refuses_what_cannot_be_a_position(axis, value, match):
    q = _HOME.copy()
    if isinstance(axis, tuple):
        q[list(axis)] += value - q[axis[0]]
    else:
        q[axis] = value
    with pytest.raises(ReadingFault, match=match):
        check_reading(q, RobotGeometry())


def test_check_reading_accepts_the_limits_and_a_count_beyond():
    g = RobotGeometry()
    q = _HOME.copy()
    q[1], q[7] = g.probe.translation_limits_mm[0] - 0.001, g.needle.insertion_limits_mm[1] + 0.001
    check_reading(q, g)


def test_retracted_takes_the_needle_out_and_keeps_the_rest():
    q = np.arange(16.0).reshape(2, 8) + 1.0
    out = retracted(q)
    np.testing.assert_array_equal(out[:, :7], q[:, :7])
    np.testing.assert_array_equal(out[:, 7], [0.0, 0.0])
    assert q[0, 7] == 8.0                                # a copy: the input is unchanged
    assert not needle_inserted(out).any() and needle_inserted(q).all()
    with pytest.raises(ShapeError, match=r"\(7,\)"):
        retracted(np.zeros(7))


#: Subscript assignments that reach index 7 of something that is not a joint vector.
_NOT_JOINTS = {("uncertainty/budget.py", "Jq"): "the tip Jacobian's column of the insertion",
               ("calibration/serial_fitness.py", "J"): "columns of a parameter Jacobian",
               ("imaging/detect.py", "acc"): "a Hough accumulator's columns (a cumulative sum)"}


def _needle_index_names(tree: ast.Module) -> set[str]:
    """Module-level names bound to the needle insertion's index (7 or JOINT_NAMES.index(...))."""
    names = set()
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name) \
                and _is_needle_index(node.value, set()):
            names.add(node.targets[0].id)
    return names


def _is_needle_index(index: ast.expr, names: set[str]) -> bool:
    if isinstance(index, ast.Tuple) and index.elts:  # q[..., 7], q[:, 7]
        index = index.elts[-1]
    if isinstance(index, ast.Constant):
        return index.value == 7 and type(index.value) is int
    if isinstance(index, ast.Name):
        return index.id in names
    if isinstance(index, ast.Call) and isinstance(index.func, ast.Attribute) and index.func.attr == "index":
        return bool(index.args) and isinstance(index.args[0], ast.Constant) and \
            index.args[0].value == "needle_insertion_mm"
    if isinstance(index, ast.Slice):  # q[6:8] = ..., q[5:] = ...
        lo = index.lower.value if isinstance(index.lower, ast.Constant) else None
        hi = 8 if index.upper is None else (index.upper.value if isinstance(index.upper, ast.Constant) else None)
        return isinstance(lo, int) and isinstance(hi, int) and lo <= 7 < hi
    return False


def needle_writes(root: Path) -> list[str]:
    """Where a module under ``root`` assigns the needle insertion, or tests it against a number
    exactly (``q[7] != 0.0``) instead of :func:`needle_inserted`: ``path:line: code``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel == "safety.py":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = _needle_index_names(tree)
        for node in ast.walk(tree):
            targets: list[ast.expr] = []
            if isinstance(node, ast.Assign):
                targets = list(node.targets)
            elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
                targets = [node.target]
            flat = [e for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t])]
            bad = [t for t in flat if isinstance(t, ast.Subscript) and _is_needle_index(t.slice, names)
                   and (rel, ast.unparse(t.value)) not in _NOT_JOINTS]
            if isinstance(node, ast.Compare) and any(isinstance(o, (ast.Eq, ast.NotEq)) for o in node.ops):
                bad += [s for s in (node.left, *node.comparators)
                        if isinstance(s, ast.Subscript) and _is_needle_index(s.slice, names)
                        and not isinstance(s.slice, ast.Slice)]
            found += [f"{rel}:{node.lineno}: {ast.unparse(node)}" for _ in bad[:1]]
    return found


def test_the_needle_insertion_is_written_in_safety_only():
    # DESIGN §9's interlock has one home: a retraction is safety.retracted (commanded by
    # insertion.retract_needle), an insert move safety.insert_holding, the test needle_inserted
    found = needle_writes(Path(trusbot.__file__).parent)
    assert found == [], "write the needle insertion through trusbot.safety:\n" + "\n".join(found)


def test_needle_writes_finds_each_form(tmp_path):
    (tmp_path / "a.py").write_text(
        "from trusbot.params import JOINT_NAMES\n_S = JOINT_NAMES.index('needle_insertion_mm')\n"
        "q[7] = 0.0\nq[..., 7] = 1\nq[6], q[7] = a, b\nq[6:8] = c\nq[_S] = 2\nif q[7] != 0.0:\n    pass\n"
        "q[2:6] = d\nq[6] = e\nx = q[7]\nif q[7] > 0:\n    pass\n", encoding="utf-8")
    found = needle_writes(tmp_path)
    assert [int(f.split(":")[1]) for f in found] == [3, 4, 5, 6, 7, 8]


from trusbot.safety import check_unhomed_move  # noqa: E402


def test_check_unhomed_move_allows_a_needle_only_retraction_alone():
    q = np.array([0.1, 5.0, 1.2, 1.9, 1.2, 1.9, 0.3, 20.0])
    check_unhomed_move(q, retracted(q))                 # out: allowed
    check_unhomed_move(q, q)                            # nothing moves: allowed
    with pytest.raises(InterlockError, match="the needle would advance"):
        check_unhomed_move(q, q + np.r_[np.zeros(7), 1e-9])
    moved = q.copy()
    moved[[1, 6]] += 0.5
    with pytest.raises(InterlockError, match=r"probe_translation_mm, needle_rotation_rad would move"):
        check_unhomed_move(q, retracted(moved))
