"""BRP sessions over ADS with a random fault at a random moment, watched from the twin's truth.

The controller (:class:`~trusbot.igtl.BRPController`) drives the real ADS driver
(:class:`~trusbot.drivers.ads.AdsRobot`) against ``trusbot sim``'s PLC
(:class:`~trusbot.sim.SimServer`, its twin on the manual clock, the PLC at ``time_scale``
times real time). A ticker thread polls the controller as the server's motion thread does;
a monitor thread samples the twin's own encoders (the truth behind the PLC, never what ADS
serves). One session: START_UP (which must recover whatever the last session left), a
registration and a random reachable target, one fault armed from :data:`FAULTS` (on the
N-th move, or on a timer at a random moment of the move), MOVE_TO_TARGET and its status.

Checked for every session, from the truth:

- MOVE_TO_TARGET 1 only with the tip, by forward kinematics of the twin's encoders, within the
  plan's tolerance of the target;
- no motion after a fault: once a status 18 is out, the twin stands still (after the PLC's own
  watchdog time when the link was down, since nobody can send a STOP then);
- the needle never moves together with the probe or the positioner (the needle inserted in
  two samples 2 ms apart and a probe or positioner joint changed between them);
- no hang: every awaited status comes within its bound;
- START_UP after the session homes (the next session's first step, and once after the last).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pyigtl

from trusbot.drivers.ads import AdsRobot
from trusbot.igtl import BRPController, Status
from trusbot.kinematics.robot import robot_fk
from trusbot.safety import needle_inserted
from trusbot.sim import SimServer
from trusbot.twin import VirtualRobot

#: The faults a session draws from, with how their argument is drawn (None: no argument).
FAULTS = ("none", "panel_stop", "hmi_stop", "done_early", "moving_flag_late", "encoder_nan", "encoder_inf",
          "encoder_negative", "encoder_frozen", "ack_never", "done_never", "link_drop", "drive_fault")
_BY_MOVE = ("panel_stop", "hmi_stop", "done_early")
#: The PLC's watchdog, s: how long the axes go on when the link is down.
WATCHDOG_S = 0.3
#: After a fault status the twin must be still within this, s (a link down: the watchdog's time more).
STILL_AFTER_S = 0.05
#: Bounds on the awaited statuses, wall s.
START_UP_S, MOVE_S = 30.0, 30.0
#: After a link drop, how long START_UP may be refused (the link down, then the driver's
#: reconnection backoff), wall s.
LINK_BACK_S = 5.0


@dataclass
class Tally:
    """What the sessions did and what broke (``violations`` must stay empty)."""

    sessions: int = 0
    outcomes: Counter = field(default_factory=Counter)  # (fault, code)
    violations: list = field(default_factory=list)
    seconds: float = 0.0
    samples: int = 0
    retries: int = 0  # START_UPs refused while a dropped link was not yet back

    def summary(self) -> str:
        codes = Counter(code for (_, code) in self.outcomes.elements())
        ok = sum(n for (f, c), n in self.outcomes.items() if c == Status.OK)
        lines = [f"{self.sessions} sessions in {self.seconds:.1f} s ({self.seconds / max(1, self.sessions):.3f} s "
                 f"each), {self.samples} truth samples; MOVE_TO_TARGET codes {dict(sorted(codes.items()))}, "
                 f"status 1 in {ok}; START_UP retried {self.retries} times while a dropped link was "
                 f"not back; violations {len(self.violations)}"]
        for fault in FAULTS:
            by = {c: n for (f, c), n in self.outcomes.items() if f == fault}
            if by:
                lines.append(f"  {fault}: {dict(sorted(by.items()))}")
        return "\n".join(lines + [f"  ! {v}" for v in self.violations[:20]])


class FaultRig:
    """The simulator, the driver and the controller of a run of sessions (close() at the end)."""

    def __init__(self, seed: int, *, time_scale: float = 100.0) -> None:
        self.sim = SimServer(VirtualRobot(scenario="ideal", rng=seed), time_scale=time_scale,
                             watchdog_timeout_s=WATCHDOG_S).start()
        self.robot = AdsRobot(self.sim.ads_url, watchdog_timeout_s=1.0, ack_timeout_s=0.5,
                              reconnect_max_s=0.2)
        self.controller = BRPController(self.robot)
        self.controller.warm_up()
        self.rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._out: list[tuple[float, object, np.ndarray]] = []  # (time, message, twin joints then)
        self._samples: list[tuple[float, np.ndarray]] = []
        self._stop = threading.Event()
        self._n = 0
        self.previous = "none"
        self.previous_link_drop = False
        self._threads = [threading.Thread(target=self._tick_loop, daemon=True),
                         threading.Thread(target=self._watch_loop, daemon=True)]
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5.0)
        self.robot.close()
        self.sim.close()

    # ---------------------------------------------------------------- threads
    def _record(self, messages) -> None:
        q = self.sim.robot.read_joints()
        now = time.monotonic()
        with self._lock:
            self._out += [(now, m, q) for m in messages]

    def _tick_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(0.005):
            now = time.monotonic()
            self._record(self.controller.tick(now - last))
            last = now

    def _watch_loop(self) -> None:
        while not self._stop.wait(0.002):
            q = self.sim.robot.read_joints()
            with self._lock:
                self._samples.append((time.monotonic(), q))

    # ---------------------------------------------------------------- messages
    def send(self, message) -> None:
        self._record(self.controller.handle(message))

    def cmd(self, phase: str) -> None:
        self._n += 1
        self.send(pyigtl.StringMessage(phase, device_name=f"CMD_{self._n}"))

    def transform(self, kind: str, matrix) -> None:
        self._n += 1
        self.send(pyigtl.TransformMessage(np.asarray(matrix, float), device_name=f"{kind}_{self._n}"))

    def await_status(self, name: str, since: float, limit_s: float):
        """The first STATUS ``name`` recorded after ``since`` (its time, message, twin joints), or None."""
        end = time.monotonic() + limit_s
        while time.monotonic() < end:
            with self._lock:
                for t, m, q in self._out:
                    if t >= since and m.message_type == "STATUS" and m.device_name == name:
                        return t, m, q
            time.sleep(0.002)
        return None

    # ---------------------------------------------------------------- a session
    def _arm(self, fault: str):
        """Arm ``fault``; return a timer for a timed one (started with the move), or None."""
        sim, rng = self.sim, self.rng
        if fault == "none":
            return None
        if fault in _BY_MOVE:
            sim.inject(fault, str(int(rng.integers(1, 3))))  # the align (1) or the insert (2)
            return None
        if fault == "moving_flag_late":
            sim.inject(fault, str(int(rng.integers(10, 80))))
            return None
        if fault.startswith("encoder_"):
            arg = str(int(rng.integers(1, 9)))
        elif fault == "done_never":
            arg = str(rng.choice(["nan", "huge", "negative", "default"]))
            arg = None if arg == "default" else arg
        elif fault == "link_drop":
            arg = f"{rng.uniform(0.1, 0.6):.2f}"
        elif fault == "drive_fault":
            arg = str(int(rng.integers(1, 9)))
        else:
            arg = None
        if fault in ("ack_never", "done_never"):  # they aim at the next command: arm now
            sim.inject(fault, arg)
            return None
        return threading.Timer(rng.uniform(0.0, 0.4), sim.inject, (fault, arg))

    def session(self, tally: Tally, fault: str | None = None) -> None:
        """One session with ``fault`` (default: drawn from :data:`FAULTS`); violations go into ``tally``."""
        fault = str(self.rng.choice(FAULTS)) if fault is None else fault
        with self._lock:
            self._out.clear()
        t0 = time.monotonic()
        previous, self.previous = self.previous, fault
        self.previous_link_drop = previous == "link_drop"
        if not self._start_up(tally, f"session {tally.sessions} ({fault}; the last: {previous})"):
            return
        for phase in ("PLANNING", "CALIBRATION"):
            self.cmd(phase)
        self.transform("CLB", np.eye(4))
        self.cmd("TARGETING")
        for _ in range(20):
            target = [self.rng.uniform(-20, 20), self.rng.uniform(-20, 20), self.rng.uniform(-215, -185)]
            since = time.monotonic()
            self.transform("TGT", np.r_[np.c_[np.eye(3), target], [[0, 0, 0, 1]]])
            got = self.await_status("TARGET", since, 10.0)
            if got is not None and got[1].code == Status.OK:
                break
        else:
            tally.violations.append(f"session {tally.sessions}: no reachable target")
            return
        plan, tolerance = self.controller.plan, self.controller.tip_tolerance_mm
        timer = self._arm(fault)
        since = time.monotonic()
        self.cmd("MOVE_TO_TARGET")
        if timer is not None:
            timer.daemon = True
            timer.start()
        got = self.await_status("MOVE_TO_TARGET", since, MOVE_S)
        where = f"session {tally.sessions} ({fault})"
        if got is None:
            tally.violations.append(f"{where}: no MOVE_TO_TARGET status within {MOVE_S} s (hang)")
            self.cmd("STOP")
            return
        t_status, status, q = got
        tally.outcomes[(fault, status.code)] += 1
        if status.code == Status.OK:
            miss = float(np.linalg.norm(robot_fk(q, self.robot.geometry).needle_tip_mm - plan.target_mm))
            if not miss <= tolerance:
                tally.violations.append(f"{where}: status 1 with the tip {miss:.4f} mm off (tolerance "
                                        f"{tolerance:.4f} mm)")
        if timer is not None:
            timer.join(1.0)  # a timed fault lands within this session
        time.sleep(0.05)
        fault_times = [t for t, m, _ in self._snapshot() if t >= since and m.message_type == "STATUS"
                       and m.code == Status.HARDWARE_FAILURE]
        if fault_times:
            grace = STILL_AFTER_S + (WATCHDOG_S + 0.2 if fault == "link_drop" else 0.0)
            time.sleep(grace + 0.05)
            self._check_still_after(tally, where, min(fault_times) + grace)
        self._check_needle_alone(tally, where, t0)
        self.sim.plc.injector.clear() if not fault.startswith("encoder_") else None
        self.sim.plc.clear_faults() if fault == "drive_fault" else None

    def _snapshot(self):
        with self._lock:
            return list(self._out)

    def _start_up(self, tally: Tally, where: str) -> bool:
        """START_UP must home; after a link drop the operator tries again until the link is back
        (at most :data:`LINK_BACK_S`), after any other fault the first START_UP must do."""
        end = time.monotonic() + (LINK_BACK_S if self.previous_link_drop else 0.0)
        while True:
            since = time.monotonic()
            self.cmd("START_UP")
            got = self.await_status("START_UP", since, START_UP_S)
            if got is not None and got[1].code == Status.OK:
                return True
            if time.monotonic() > end:
                break
            tally.retries += 1
            time.sleep(0.1)
        why = "none" if got is None else f"{got[1].code} {got[1].status_string}"
        tally.violations.append(f"{where}: START_UP did not recover the robot: {why}")
        return False

    def _check_still_after(self, tally: Tally, where: str, t_still: float) -> None:
        with self._lock:
            after = [q for t, q in self._samples if t >= t_still]
        moved = [i for i in range(1, len(after)) if not np.array_equal(after[i], after[i - 1])]
        if moved:
            tally.violations.append(f"{where}: the twin moved after the fault status "
                                    f"({len(moved)} of {len(after)} samples changed)")

    def _check_needle_alone(self, tally: Tally, where: str, t0: float) -> None:
        with self._lock:
            samples = [q for t, q in self._samples if t >= t0]
            tally.samples += len(samples)
            self._samples = self._samples[-1:]
        if len(samples) < 2:
            return
        q = np.array(samples)
        # both samples inserted: a needle-only retraction followed at once by a positioner move
        # (or an align by the insert) may fall between two samples
        inserted = needle_inserted(q[1:]) & needle_inserted(q[:-1])
        moved = np.any(q[1:, :6] != q[:-1, :6], axis=1)
        bad = np.flatnonzero(inserted & moved)
        if bad.size:
            i = int(bad[0])
            tally.violations.append(f"{where}: probe/positioner moved with the needle at "
                                    f"{max(q[i, 7], q[i + 1, 7]):.3f} mm ({bad.size} samples)")


def run_sessions(n: int, seed: int, *, time_scale: float = 100.0, limit_s: float | None = None,
                 every_fault: bool = False, faults: tuple[str, ...] = FAULTS) -> Tally:
    """``n`` sessions with random faults of ``faults`` (``every_fault``: each in turn, at a random
    moment and argument); stop early (a violation) after ``limit_s`` wall s."""
    tally = Tally()
    rig = FaultRig(seed, time_scale=time_scale)
    start = time.monotonic()
    try:
        for i in range(n):
            rig.session(tally, faults[i % len(faults)] if every_fault else str(rig.rng.choice(faults)))
            tally.sessions += 1
            if len(tally.violations) >= 20:
                break
            if limit_s is not None and time.monotonic() - start > limit_s:
                tally.violations.append(f"the run took more than {limit_s} s: stopped after {tally.sessions}")
                break
        rig.previous_link_drop = rig.previous == "link_drop"
        rig._start_up(tally, "after the last session")
    finally:
        tally.seconds = time.monotonic() - start
        with rig._lock:
            rig._out.clear()
        rig.close()
    return tally


if __name__ == "__main__":  # a quick look: python tests/hardware/brp_fault_sessions.py N SEED
    import sys
    t = run_sessions(int(sys.argv[1]) if len(sys.argv) > 1 else 20, int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    print(t.summary())
