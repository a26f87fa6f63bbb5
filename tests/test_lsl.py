"""The LSL sensor against a real LSL outlet in the same process."""

import time
import uuid

import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl", reason="pylsl is not installed (pip install pylsl)")

from mixip.sensors.lsl import LslReceiver  # noqa: E402
from mixip.testing import check_sensor  # noqa: E402


@pytest.fixture()
def outlet():
    name = f"mixip-test-{uuid.uuid4().hex[:8]}"
    info = pylsl.StreamInfo(name, "Mocap", 4, 30.0, "float32", name)
    out = pylsl.StreamOutlet(info)
    yield name, out
    del out


def _receiver(outlet, **kw):
    name, out = outlet
    receiver = LslReceiver(name=name, resolve_timeout=5.0, **kw)
    # samples pushed before the inlet is a consumer of the outlet are not sent to it
    assert out.wait_for_consumers(10.0), "the inlet did not connect to the outlet"
    time.sleep(0.2)
    return receiver


def test_samples_arrive_in_order_with_the_chosen_channels(outlet):
    _, out = outlet
    receiver = _receiver(outlet, channels=[2, 0])
    try:
        for i in range(5):
            out.push_sample([i, i + 0.5, 10.0 * i, -1.0])
        out.push_sample([1.0, np.nan, np.nan, 0.0])            # dropped: not finite
        out.push_sample([7.0, 0.0, 70.0, 0.0])
        got = [receiver.read(2.0) for _ in range(6)]
        assert [r.values.tolist() for r in got] == [[10.0 * i, float(i)] for i in range(5)] + [
            [70.0, 7.0]]
        assert [r.seq for r in got] == list(range(6))
        assert all(b.t >= a.t for a, b in zip(got, got[1:], strict=False))
        assert receiver.stats == {"received": 7, "delivered": 6, "malformed": 1,
                                  "out_of_order": 0}
        assert receiver.read(0.05) is None
    finally:
        receiver.close()
        receiver.close()


def test_a_dropped_sample_does_not_end_the_wait(outlet):
    """After a malformed sample, read keeps waiting for the next one up to its timeout."""
    import threading

    _, out = outlet
    receiver = _receiver(outlet, channels=[0])
    try:
        out.push_sample([np.nan, 0.0, 0.0, 0.0])                 # dropped: not finite
        late = threading.Timer(0.3, out.push_sample, args=([5.0, 0.0, 0.0, 0.0],))
        late.start()
        t0 = time.monotonic()
        got = receiver.read(10.0)
        late.join()
        assert got is not None and got.values.tolist() == [5.0]
        assert time.monotonic() - t0 >= 0.25                      # it waited for the sample
        assert receiver.stats["malformed"] == 1
    finally:
        receiver.close()


def test_it_passes_the_sensor_checks(outlet):
    _, out = outlet
    receiver = _receiver(outlet)
    for i in range(3):
        out.push_sample([i, 0.0, 0.0, 0.0])
    check_sensor(receiver, timeout=1.0)


def test_it_says_what_is_wrong(outlet):
    name, _ = outlet
    with pytest.raises(ValueError, match="give at least one"):
        LslReceiver()
    with pytest.raises(TimeoutError, match="no LSL stream with name='nope' appeared"):
        LslReceiver(name="nope", resolve_timeout=0.2)
    with pytest.raises(ValueError, match=r"indices of the stream's 4 channels, got \[4\]"):
        LslReceiver(name=name, channels=[4])
