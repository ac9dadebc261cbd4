"""OpenIGTLink messages (igtl/messages.py): a tracker's TRANSFORM through the checked framing."""

import socket

import numpy as np
import pytest

pytest.importorskip("pyigtl")

from trusbot.igtl.messages import pack, read_message, reading_is_valid, transform_message


def _through_the_wire(message):
    a, b = socket.socketpair()
    with a, b:
        a.sendall(pack(message))
        b.settimeout(2.0)
        return read_message(b)


@pytest.mark.parametrize("valid", [True, False])
def test_a_stamped_transform_arrives_with_its_time_and_validity(valid):
    T = np.eye(4)
    T[:3, 3] = [1.5, -2.25, 300.0]
    got = _through_the_wire(transform_message("NeedleTipToTracker", T, timestamp=1_700_000_000.25, valid=valid))
    assert got.device_name == "NeedleTipToTracker"
    assert got.timestamp == pytest.approx(1_700_000_000.25, abs=1e-6)
    np.testing.assert_array_equal(np.asarray(got.matrix)[:3, 3], T[:3, 3])
    assert reading_is_valid(got) is valid
    assert got.header_version == (1 if valid else 2)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_position_with_non_finite_values_is_refused_as_a_transform_is(bad):
    # a tracker may send POSITION instead of TRANSFORM (trackers/igtl.py reads both): a NaN or
    # inf coordinate is not a reading to believe, so the framing refuses it like a TRANSFORM's
    import pyigtl

    from trusbot.igtl.messages import MessageError

    message = pyigtl.PositionMessage(positions=[[1.0, bad, 3.0]], quaternions=[[0.0, 0.0, 0.0, 1.0]],
                                     device_name="NeedleTipToTracker")
    with pytest.raises(MessageError, match="non-finite"):
        _through_the_wire(message)
    ok = _through_the_wire(pyigtl.PositionMessage(positions=[[1.0, 2.0, 3.0]], quaternions=[[0.0, 0.0, 0.0, 1.0]],
                                               device_name="NeedleTipToTracker"))
    np.testing.assert_array_equal(np.asarray(ok.positions, float).reshape(-1)[:3], [1.0, 2.0, 3.0])
