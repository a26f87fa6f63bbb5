"""The fixed-rate control loop: sensor -> session -> robot, with every arrow logged.

One loop drives every world: a skeleton stream or a log replay as the :class:`Sensor`, a
UR arm, its loopback fake or a simulated robot as the :class:`Robot`, an MCAP file as the
:class:`Recorder` (the protocols of :mod:`mixip.interfaces`). Each tick, on an absolute
schedule of period ``1 / rate_hz`` (so it does not drift):

1. every reading that arrived since the last tick goes through ``session.step`` in order
   (with its ``data["phase"]`` as the phase when the source knows it, e.g. a replay);
2. the sensor watchdog halts the session when no reading came for ``watchdog_s``;
3. each robot's state is read; a fault (protective stop, lost connection) halts;
4. each robot is commanded its part of the session's command at the phase extrapolated to
   the tick (the phase estimate plus its velocity times the readings that would have come
   since; the last command when the velocity is unknown), reached one period later.

A halt stops every robot, is logged on ``/mixip/halt`` and (by default) ends the run; so
does Ctrl-C or SIGTERM, the end of a replayed log, ``duration_s`` or ``ticks``. The run
always stops the robots and closes the recorder on the way out.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .validation import check_int, check_positive_float

if TYPE_CHECKING:
    from .interfaces import Reading, Recorder, Robot, Sensor
    from .pipeline import Session, StepResult

__all__ = ["Loop", "LoopStats"]


@dataclass
class LoopStats:
    """What a :meth:`Loop.run` did.

    Attributes
    ----------
    ticks : int
        Ticks run.
    readings : int
        Readings passed to the session.
    commands : int
        Commands sent (to each robot).
    duration_s : float
        Wall-clock time of the run.
    period_p50_ms, period_p99_ms : float
        Median and 99th percentile of the time between consecutive tick starts.
    period_error_p99_ms : float
        99th percentile of ``|period - 1 / rate_hz|``.
    tick_p50_ms, tick_p99_ms : float
        Median and 99th percentile of a tick's own work (reading, stepping, commanding).
    missed : int
        Ticks that started more than one period after their deadline (skipped slots).
    missed_own : int
        Of those, the ones whose previous tick's own work took longer than a period (the
        loop's fault, not the operating system's).
    halts : int
        Halts (0 or 1 unless ``stop_on_halt=False``).
    reasons : list of str
        Why each halt happened.
    stopped_by : str
        ``"duration"``, ``"ticks"``, ``"signal"``, ``"halt"``, ``"sensor end"`` or
        ``"stop()"``.
    """

    ticks: int = 0
    readings: int = 0
    commands: int = 0
    duration_s: float = 0.0
    period_p50_ms: float = math.nan
    period_p99_ms: float = math.nan
    period_error_p99_ms: float = math.nan
    tick_p50_ms: float = math.nan
    tick_p99_ms: float = math.nan
    missed: int = 0
    missed_own: int = 0
    halts: int = 0
    reasons: list[str] = field(default_factory=list)
    stopped_by: str = ""

    def as_dict(self) -> dict[str, Any]:
        """The statistics as a JSON-serialisable dict."""
        return asdict(self)


def _percentiles(values: list[float], scale: float = 1e3) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    p50, p99 = np.percentile(np.asarray(values), [50, 99])
    return float(p50) * scale, float(p99) * scale


class Loop:
    """Run a session between a sensor and robots at a fixed rate.

    Parameters
    ----------
    sensor : Sensor
        Source of the observed agent's readings (``Reading.values`` shape ``(P,)``).
    session : Session
        A session of the fitted model (``model.session(...)``).
    robot : Robot or mapping of str to Robot, optional
        The controlled agent's robot, given the whole command (shape ``(Q,)``); or one robot
        per controlled agent name, each given its agent's part. ``None``: predict and log
        without moving anything.
    rate_hz : float
        Ticks per second.
    recorder : Recorder, optional
        Log of readings (``sensor.topic``, default ``"/sensor"``), robot states
        (``robot.topic``, default ``"/robot/<agent>/state"``), ``/mixip/phase``,
        ``/mixip/command`` (the predicted command and its standard deviation, ``std``) and
        ``/mixip/halt``. Every joint or DOF vector is the message's
        ``values`` (so ``load_demonstrations(log, agents, topics=[...])`` reads any of
        them back). Every message is logged at the loop's clock (one time base for all
        topics, so the log aligns); its ``t`` field keeps the source's own timestamp.
        Closed when the run ends.
    watchdog_s : float or None
        Halt when no reading arrives for this long once the first has (``None``: never).
    first_reading_s : float or None
        Halt when no reading at all arrives for this long after the start.
    stop_on_halt : bool
        End the run at the first halt (default); otherwise keep reading and logging
        without commanding (a halt whose reason stays the same is counted and logged
        once; a new reason is a new halt).
    status : callable, optional
        Receives a one-line status about twice a second (e.g. to print it).
    clock, sleep : callable
        Monotonic clock in seconds and its sleep (tests pass a simulated pair).

    Examples
    --------
    >>> loop = Loop(sensor, model.session(), robot, rate_hz=125, recorder=log)  # doctest: +SKIP
    >>> stats = loop.run(duration_s=10.0)  # doctest: +SKIP
    """

    def __init__(self, sensor: Sensor, session: Session,
                 robot: Robot | Mapping[str, Robot] | None = None, *, rate_hz: float = 125.0,
                 recorder: Recorder | None = None, watchdog_s: float | None = 0.5,
                 first_reading_s: float | None = 10.0, stop_on_halt: bool = True,
                 status: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not callable(getattr(sensor, "read", None)):
            raise ValueError(f"sensor must have a read(timeout) method (mixip.interfaces."
                             f"Sensor), got {sensor!r}")
        if not callable(getattr(session, "step", None)):
            raise ValueError(f"session must be a mixip Session (model.session()), got "
                             f"{session!r}")
        self.sensor, self.session, self.recorder = sensor, session, recorder
        self.rate_hz = check_positive_float(rate_hz, "rate_hz")
        self.period = 1.0 / self.rate_hz
        self.watchdog_s = None if watchdog_s is None else check_positive_float(
            watchdog_s, "watchdog_s")
        self.first_reading_s = None if first_reading_s is None else check_positive_float(
            first_reading_s, "first_reading_s")
        self.stop_on_halt = bool(stop_on_halt)
        self.status = status
        self.clock, self.sleep = clock, sleep
        self.robots = self._robot_slices(robot, session)
        self._stop = threading.Event()
        self._stop_reason = "stop()"

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _robot_slices(robot: Any, session: Any) -> list[tuple[str, Any, slice]]:
        """``(name, robot, command slice)`` per robot."""
        if robot is None:
            return []
        model = session.model
        n_command = len(model.controlled_dofs_)
        if not isinstance(robot, Mapping):
            return [(getattr(robot, "name", "robot"), robot, slice(0, n_command))]
        parts, start = {}, 0
        for agent in model.agents_:
            if agent.name != model.observed:
                parts[agent.name] = slice(start, start + agent.dofs)
                start += agent.dofs
        unknown = [name for name in robot if name not in parts]
        if unknown:
            raise ValueError(f"robots given for {unknown}, which are not controlled agents "
                             f"of the model; its controlled agents are {list(parts)}")
        return [(name, r, parts[name]) for name, r in robot.items()]

    def stop(self, reason: str = "stop()") -> None:
        """Ask the run to end after the current tick (thread- and signal-safe)."""
        self._stop_reason = reason
        self._stop.set()

    # ------------------------------------------------------------------ logging
    def _log(self, topic: str, t: float, message: dict[str, Any]) -> None:
        if self.recorder is not None:
            self.recorder.write(topic, t, message)

    def _log_reading(self, reading: Reading, out: StepResult, now: float) -> None:
        if self.recorder is None:
            return
        t = reading.t
        self._log(getattr(self.sensor, "topic", "/sensor"), now,
                  {"t": t, "seq": reading.seq, "values": reading.values.tolist(),
                   **reading.data})
        self._log("/mixip/phase", now, {"t": t, "phase": out.phase, "std": out.phase_std,
                                      "responsibilities": out.responsibilities.tolist()})

    # ------------------------------------------------------------------ the run
    def run(self, duration_s: float | None = None, ticks: int | None = None) -> LoopStats:
        """Tick until a halt, a signal, the sensor's end, ``duration_s`` or ``ticks``.

        Parameters
        ----------
        duration_s : float, optional
            Wall-clock seconds to run.
        ticks : int, optional
            Number of ticks to run.

        Returns
        -------
        LoopStats
        """
        if duration_s is not None:
            duration_s = check_positive_float(duration_s, "duration_s")
        if ticks is not None:
            ticks = check_int(ticks, "ticks", minimum=1)
        self._stop.clear()
        restore = self._install_signals()
        stats = LoopStats()
        try:
            self._ticks(stats, duration_s, ticks)
        finally:
            for _, robot, _ in self.robots:
                robot.stop()
            restore()
            if self.recorder is not None:
                self.recorder.close()
        return stats

    def _install_signals(self) -> Callable[[], None]:
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

        def handler(signum: int, frame: Any) -> None:
            self.stop("signal")

        for sig in previous:
            signal.signal(sig, handler)

        def restore() -> None:
            for sig, old in previous.items():
                signal.signal(sig, old)

        return restore

    def _ticks(self, stats: LoopStats, duration_s: float | None, ticks: int | None) -> None:
        clock, period = self.clock, self.period
        start = clock()
        deadline = start
        last_start = None
        last_work = 0.0
        periods, errors, works = [], [], []
        last_reading_at = None
        last_out: StepResult | None = None
        reading_dt = math.nan            # seconds between readings (their own clock)
        last_reading_t = math.nan
        last_halt: str | None = None     # after a halt: no more commands, no repeated halts
        next_status = start + 0.5
        while True:
            now = clock()
            if last_start is not None:
                periods.append(now - last_start)
                errors.append(abs(now - last_start - period))
            last_start = now
            stats.ticks += 1
            halt = None
            # 1. readings, in order
            while (reading := self.sensor.read(0.0)) is not None:
                out = self.session.step(reading.values, phase=reading.data.get("phase"),
                                        t=reading.t)
                stats.readings += 1
                self._log_reading(reading, out, now)
                if not math.isnan(last_reading_t) and reading.t > last_reading_t:
                    gap = reading.t - last_reading_t
                    reading_dt = gap if math.isnan(reading_dt) else 0.8 * reading_dt + 0.2 * gap
                last_reading_t, last_reading_at, last_out = reading.t, now, out
                if out.halted:
                    halt = out.reason or "the session halted"
                    break
            # 2. watchdog
            if halt is None:
                halt = self._silence(now, start, last_reading_at)
            # 3. robot states
            for name, robot, _ in self.robots:
                state = robot.state()
                if self.recorder is not None:
                    self._log(getattr(robot, "topic", f"/robot/{name}/state"), now,
                              {"t": state.t, "values": np.asarray(state.q).tolist(),
                               "qd": np.asarray(state.qd).tolist(), "fault": state.fault,
                               **state.fields})
                if halt is None and state.fault:
                    halt = f"{name}: {state.fault}"
            # 4. commands
            if (halt is None and last_halt is None and last_out is not None
                    and not self.session.halted):
                self._command(now, last_reading_at, reading_dt, stats)
            if halt is not None and halt != last_halt:
                self._halt(halt, now, stats)
                last_halt = halt
                if self.stop_on_halt:
                    stats.stopped_by = "halt"
            last_work = clock() - now
            works.append(last_work)
            if self.status is not None and now >= next_status:
                next_status = now + 0.5
                self.status(self._status_line(stats, last_out, now - start))
            stopped = self._finished(stats, now - start, duration_s, ticks)
            if stopped:
                stats.stopped_by = stats.stopped_by or stopped
                break
            deadline += period
            delay = deadline - clock()
            if delay > 0:
                self.sleep(delay)
            elif -delay > period:                        # a slot was missed: skip it
                stats.missed += 1
                if last_work > period:
                    stats.missed_own += 1
                deadline = clock()
        stats.duration_s = clock() - start
        stats.period_p50_ms, stats.period_p99_ms = _percentiles(periods)
        stats.period_error_p99_ms = _percentiles(errors)[1]
        stats.tick_p50_ms, stats.tick_p99_ms = _percentiles(works)

    def _silence(self, now: float, start: float, last_reading_at: float | None) -> str | None:
        if last_reading_at is None:
            if self.first_reading_s is not None and now - start > self.first_reading_s:
                return f"no reading from the sensor in the first {self.first_reading_s:g} s"
            return None
        if self.watchdog_s is not None and now - last_reading_at > self.watchdog_s:
            return (f"sensor silent for {now - last_reading_at:.3f} s (watchdog "
                    f"{self.watchdog_s:g} s)")
        return None

    def _command(self, now: float, last_reading_at: float, reading_dt: float,
                 stats: LoopStats) -> None:
        session = self.session
        command, cov = session.last_command, None       # the band: only when it is logged
        estimate = session.last_estimate
        velocity = estimate.velocity
        if math.isfinite(velocity) and math.isfinite(reading_dt) and reading_dt > 0:
            ahead = velocity * (now + self.period - last_reading_at) / reading_dt
            phase = min(max(estimate.phase + ahead + session.lookahead, 0.0), 1.0)
            if self.recorder is None:         # the band is only logged: its cost only then
                command = session.command_mean_at(phase)
            else:
                command, cov = session.command_at(phase)
        if not np.all(np.isfinite(command)):
            return
        for _, robot, part in self.robots:
            robot.command(command[part], self.period)
        stats.commands += 1
        if self.recorder is not None:         # the prediction: the command and its band
            if cov is None:
                cov = session.last_command_cov
            std = np.sqrt(np.clip(np.diagonal(cov), 0.0, None))
            self._log("/mixip/command", now, {"t": now, "values": command.tolist(),
                                              "std": std.tolist(), "dt": self.period})

    def _halt(self, reason: str, now: float, stats: LoopStats) -> None:
        stats.halts += 1
        stats.reasons.append(reason)
        for _, robot, _ in self.robots:
            robot.stop()
        self._log("/mixip/halt", now, {"t": now, "reason": reason})
        flush = getattr(self.recorder, "flush", None)
        if callable(flush):                  # the halt reaches the disk at once
            flush()

    def _finished(self, stats: LoopStats, elapsed: float, duration_s: float | None,
                  ticks: int | None) -> str:
        if stats.stopped_by == "halt":
            return "halt"
        if self._stop.is_set():
            return self._stop_reason
        if getattr(self.sensor, "finished", False):
            return "sensor end"
        if duration_s is not None and elapsed >= duration_s:
            return "duration"
        if ticks is not None and stats.ticks >= ticks:
            return "ticks"
        return ""

    @staticmethod
    def _status_line(stats: LoopStats, out: StepResult | None, elapsed: float) -> str:
        phase = "  -  " if out is None else f"{out.phase:5.3f}"
        state = "halted" if stats.halts else "running"
        return (f"t {elapsed:7.1f} s  ticks {stats.ticks:7d}  readings {stats.readings:6d}  "
                f"phase {phase}  missed {stats.missed}  {state}")
