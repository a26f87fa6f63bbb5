"""Readings from a Lab Streaming Layer stream (pylsl): motion capture, skeleton bridges.

Many trackers and Kinect bridges publish on LSL: one sample per frame, a fixed number of
``float32`` channels, timestamps on the sender's LSL clock. :class:`LslReceiver` finds a
stream by name and/or type, selects the observed agent's channels and turns every sample
into a :class:`~mixip.interfaces.Reading` with its timestamp mapped onto this machine's
LSL clock (``time_correction``). ``pylsl`` (which ships liblsl in its wheels) is imported
when a receiver is made: ``pip install pylsl``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mixip.interfaces import Reading
from mixip.validation import check_positive_float

__all__ = ["LslReceiver"]


def _pylsl() -> Any:
    try:
        import pylsl
    except ImportError as exc:                 # pragma: no cover - depends on the install
        raise RuntimeError("the LSL sensor needs pylsl: pip install pylsl") from exc
    return pylsl


class LslReceiver:
    """A :class:`~mixip.interfaces.Sensor` of one LSL stream's samples.

    Parameters
    ----------
    name : str, optional
        The stream's name (``StreamInfo.name``).
    type : str, optional
        Its content type (e.g. ``"Mocap"``); at least one of ``name`` and ``type``.
    channels : sequence of int, optional
        The channels that are the observed agent's DOFs, in order (default: all).
    resolve_timeout : float
        Seconds to wait for the stream to appear on the network.
    topic : str
        The topic the loop logs the readings on.

    Attributes
    ----------
    stats : dict
        ``received`` samples, ``delivered``, ``malformed`` (non-finite values: dropped)
        and ``out_of_order`` (a timestamp older than the last delivered: dropped).

    Raises
    ------
    ValueError
        For no ``name`` and no ``type``, or ``channels`` outside the stream's.
    TimeoutError
        When no such stream appears within ``resolve_timeout``.
    """

    def __init__(self, name: str | None = None, type: str | None = None, *,  # noqa: A002
                 channels: Sequence[int] | None = None, resolve_timeout: float = 5.0,
                 topic: str = "/lsl") -> None:
        if not name and not type:
            raise ValueError("an LSL stream is found by name= and/or type=; give at least one")
        pylsl = _pylsl()
        timeout = check_positive_float(resolve_timeout, "resolve_timeout")
        if name and type:
            query = f"name='{name}' and type='{type}'"
            found = pylsl.resolve_bypred(query, 1, timeout)
        else:
            prop, value = ("name", name) if name else ("type", type)
            query = f"{prop}='{value}'"
            found = pylsl.resolve_byprop(prop, value, 1, timeout)
        if not found:
            raise TimeoutError(f"no LSL stream with {query} appeared in {timeout:g} s")
        info = found[0]
        n = info.channel_count()
        chosen = list(range(n)) if channels is None else list(channels)
        bad = [c for c in chosen if isinstance(c, bool) or not isinstance(c, int)
               or not 0 <= c < n]
        if bad or not chosen:
            raise ValueError(f"channels must be indices of the stream's {n} channels, got "
                             f"{list(channels or [])}")
        self.channels = np.asarray(chosen)
        self.topic = topic
        self.stream_name = info.name()
        self._inlet = pylsl.StreamInlet(info, max_buflen=60, recover=True)
        self._inlet.open_stream(timeout)
        self._correction = self._inlet.time_correction(timeout)
        self._last_t = -math.inf
        self._seq = 0
        self._closed = False
        self.stats = {"received": 0, "delivered": 0, "malformed": 0, "out_of_order": 0}

    def read(self, timeout: float | None = None) -> Reading | None:
        """The next sample, waiting at most ``timeout`` seconds (``None``: block).

        A dropped sample (malformed or out of order) does not end the wait: the next one
        is awaited for what is left of ``timeout``.
        """
        if self._closed:
            return None
        wait = 1e9 if timeout is None else max(float(timeout), 0.0)
        deadline = time.monotonic() + wait
        while True:
            sample, stamp = self._inlet.pull_sample(timeout=wait)
            if sample is None:
                return None
            self.stats["received"] += 1
            values = np.asarray(sample, dtype=np.float64)[self.channels]
            t = float(stamp) + self._correction
            if not (np.all(np.isfinite(values)) and math.isfinite(t)):
                self.stats["malformed"] += 1
            elif t < self._last_t:
                self.stats["out_of_order"] += 1
            else:
                self._last_t = t
                self._seq += 1
                self.stats["delivered"] += 1
                return Reading(t, self._seq - 1, values, {"stream": self.stream_name})
            wait = max(deadline - time.monotonic(), 0.0)   # dropped: wait for the next one

    def close(self) -> None:
        """Close the inlet; safe to call twice."""
        if not self._closed:
            self._closed = True
            self._inlet.close_stream()
