"""Driving an avalanche run: the stepper, the wave tracker and observers.

:class:`AvalancheRun` advances a :class:`~pft_fem.avalanche.stepper.TimeStepper`
output interval by output interval, measures the wave
(:class:`~pft_fem.avalanche.diagnostics.WaveTracker`) and hands each output to
its observers (:mod:`pft_fem.avalanche.observers`: VTU series, time series,
profiles, checkpoints), as py-pde's trackers: the solver never opens a file.
It stops at the end time, when the wave is stationary in its own frame (if
asked), when no moving layer is left, or when the solver stops
(:class:`~pft_fem.avalanche.stepper.SolverStop`, kept in the outcome).
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field

from .diagnostics import ARREST_VELOCITY, WaveTracker, column_profiles_of, stationary_status
from .stepper import SolverStop, TimeStepper

__all__ = ["Observer", "Output", "RunOutcome", "AvalancheRun", "BackgroundWriter"]


class BackgroundWriter:
    """Runs the observers' file writes on one worker thread, in the order submitted,
    while the solver goes on (numpy, zlib and the file system release the GIL, so
    the writes use the second core).  :meth:`flush` waits for everything submitted
    and re-raises the first error of a write (also raised by the next
    :meth:`submit`); ``enabled=False`` writes at once, in the caller's thread."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def _work(self, jobs: queue.Queue):
        while True:
            job = jobs.get()
            try:
                if job is not None and self._error is None:
                    job[0](*job[1])
            except BaseException as e:  # handed to the main thread by flush/submit
                self._error = e
            finally:
                jobs.task_done()
            if job is None:
                return

    def _raise(self):
        if self._error is not None:
            e, self._error = self._error, None
            raise e

    def submit(self, fn, *args):
        """``fn(*args)`` on the worker (the arguments must not change afterwards)."""
        self._raise()
        if not self.enabled:
            fn(*args)
            return
        if self._queue is None:
            self._queue = queue.Queue()
            self._thread = threading.Thread(target=self._work, args=(self._queue,),
                                            name="pft-writer", daemon=True)
            self._thread.start()
        self._queue.put((fn, args))

    def flush(self):
        """Wait until every submitted write is done; re-raise a write's error."""
        if self._queue is not None:
            self._queue.join()
        self._raise()

    def close(self, raise_error: bool = True):
        """:meth:`flush`, then end the worker thread and wait for it (``raise_error=False``:
        a write's error is dropped, e.g. while another error propagates); the process
        then has no thread of the writer left (the figures fork it)."""
        try:
            if raise_error:
                self.flush()
            elif self._queue is not None:
                self._queue.join()
        finally:
            if self._queue is not None:
                self._queue.put(None)
                self._queue = None
                self._thread.join()
                self._thread = None


@dataclass
class Output:
    """One output of the run: the state, its column profiles and wave snapshot."""

    index: int
    state: object
    columns: dict
    snapshot: object
    final: bool = False
    stopping: bool = False


class Observer:
    """Base class of the run's observers; every hook is optional."""

    def initial(self, run: AvalancheRun, out: Output):
        """The initial state of a fresh (not resumed) run."""

    def output(self, run: AvalancheRun, out: Output):
        """An output at the end of an interval (``out.final``: the last one)."""

    def finish(self, run: AvalancheRun, outcome: RunOutcome):
        """The run has ended (also after a solver stop)."""

    def state_dict(self) -> dict:
        """What a checkpoint must keep to resume this observer."""
        return {}

    def load_state(self, d: dict, t: float):
        """Resume from a checkpoint taken at time ``t``."""


@dataclass
class RunOutcome:
    status: str = "end time reached"
    error: SolverStop | None = None
    resumed_from: float | None = None
    last_dt: float = float("nan")
    wall: float = 0.0
    log: list = field(default_factory=list)


class AvalancheRun:
    """``AvalancheRun(problem, stepper, tracker, t_end, interval, observers).run()``.

    ``progress(done, total, note)`` is called after every step;
    ``log`` collects the run's decisions: step cuts and rejections (from the
    stepper), changes of the step size by more than ``STEP_CHANGE``, one line
    per output interval (steps, step range, Newton iterations, factorizations),
    the stationarity check at every output, and why the run stopped.  With
    ``log_steps`` every accepted step gets a line as well."""

    STEP_CHANGE = 1.5  # a step-size change of more than this factor gets a log line

    def __init__(self, problem, stepper: TimeStepper, tracker: WaveTracker, t_end: float,
                 interval: float, observers=(), progress=None, stop_when_stationary=True,
                 log: list | None = None, log_steps: bool = False):
        self.problem = problem
        self.stepper = stepper
        self.tracker = tracker
        self.t_end = float(t_end)
        self.interval = float(interval)
        self.observers = list(observers)
        self.progress = progress
        self.stop_when_stationary = stop_when_stationary
        self.n_out = 0
        self.outcome = RunOutcome(log=log if log is not None else [])
        self.log_steps = bool(log_steps)
        self._logged_dt = None
        self.writer = BackgroundWriter()  # the observers' file writes
        stepper.log = self.log

    def log(self, msg: str):
        self.outcome.log.append(msg)

    def checkpoint_state(self) -> dict:
        """Everything but the stepper's arrays that a checkpoint keeps."""
        return {"tracker": self.tracker.state_dict(), "n_out": self.n_out, "t": self.stepper.t,
                "log": list(self.outcome.log),
                "observers": [o.state_dict() for o in self.observers]}

    def resume(self, data: dict, extra: dict):
        """Continue from a checkpoint (``data``: the stepper's arrays)."""
        self.stepper.restore(data)
        self.tracker.load_state(extra["tracker"])
        self.n_out = int(extra["n_out"])
        self.outcome.log[:] = list(extra.get("log", []))
        for o, d in zip(self.observers, extra.get("observers", []), strict=False):
            o.load_state(d, self.stepper.t)
        self.outcome.resumed_from = self.stepper.t
        self.log(f"resumed from checkpoint at t = {self.stepper.t:.6g}")

    def _output(self, final=False) -> Output:
        stp = self.stepper
        st = stp.state
        cols = column_profiles_of(self.problem, st)
        frame = None
        if stp.frame is not None or not self.problem.ref.periodic:
            frame = (stp.frame_position, stp.frame_speed, stp.budget[0], *stp.rates)
        snap = self.tracker.observe(st, cols, frame)
        return Output(self.n_out, st, cols, snap, final)

    def _log_step(self, si):
        """A line per step (``log_steps``), or when the step changed by a large factor."""
        if self.log_steps:
            self.log(f"step {si.step}: t = {si.t:.6g}, dt = {si.dt:.4g}, order {si.order}, "
                     f"{si.iterations} Newton iterations, {si.jacobians} factorizations, "
                     f"error estimate {si.error:.3g}")
        last = self._logged_dt
        if last is None or max(si.dt / last, last / si.dt) > self.STEP_CHANGE:
            if last is not None:
                self.log(f"t = {si.t:.6g}: step size {last:.4g} -> {si.dt:.4g} (error estimate "
                         f"{si.error:.3g}; next step proposed {si.dt_next:.4g})")
            self._logged_dt = si.dt

    def _advance(self, t_next, nsteps0, wall0):
        st = self.stepper
        t0, n0, s0 = st.t, st.nstep, dict(st.stats)
        dts = []
        for si in st.advance(t_next):
            self.outcome.last_dt = si.dt
            dts.append(si.dt)
            self._log_step(si)
            if self.progress:
                rate = (st.nstep - nsteps0) / max(time.perf_counter() - wall0, 1e-9)
                self.progress(float(st.t), self.t_end,
                              f"dt={si.dt:.3g} steps/s={rate:.2f} newton={si.iterations}")
        d = {k: st.stats[k] - s0.get(k, 0) for k in st.stats}
        if dts:
            self.log(f"t = {t0:.6g} -> {st.t:.6g}: {st.nstep - n0} steps, dt {min(dts):.4g}.."
                     f"{max(dts):.4g}, {d['newton_iterations']} Newton iterations, "
                     f"{d['jacobians']} factorizations ({d['translated_factorizations']} moved "
                     f"with the wave), {d['rejected']} rejected, {d['cuts']} cuts")

    def _stop_reason(self, out: Output, stationary: bool):
        snaps = self.tracker.snapshots
        if (not out.snapshot.exists and len(snaps) > 2 and not snaps[-2].exists
                and max(snaps[-1].surface_velocity_max, snaps[-2].surface_velocity_max)
                < ARREST_VELOCITY):
            return "arrested: no moving layer left"
        if stationary and self.stop_when_stationary:
            return stationary_status(out.snapshot, self.problem.ref.L, self.tracker.h_bed,
                                     self.tracker.threshold)
        return None

    def run(self) -> RunOutcome:
        wall0 = time.perf_counter()
        st = self.stepper
        oc = self.outcome
        oc.last_dt = st.dt
        if oc.resumed_from is None:
            first = self._output()
            for o in self.observers:
                o.initial(self, first)
        nsteps0 = st.nstep
        try:
            while st.t < self.t_end - 1e-9:
                self._advance(min((self.n_out + 1) * self.interval, self.t_end), nsteps0, wall0)
                self.n_out += 1
                out = self._output(final=st.t >= self.t_end - 1e-9)
                reason = self._stop_reason(out, self.tracker.stationary())
                self.log(f"t = {st.t:.6g}: stationarity check: "
                         f"{self.tracker.stationarity_report()}")
                out.stopping = reason is not None and not reason.startswith("arrested")
                for o in self.observers:
                    o.output(self, out)
                if reason is not None:
                    oc.status = reason
                    self.log(f"t = {st.t:.6g}: run stopped: {reason}")
                    break
            else:
                self.log(f"t = {st.t:.6g}: end time reached")
        except SolverStop as e:
            oc.status = "stopped by the solver"
            oc.error = e
            self.log(str(e))
        except BaseException:
            self.writer.close(raise_error=False)
            raise
        try:
            self.writer.flush()  # the outputs so far are on disk before the last ones
            oc.wall = time.perf_counter() - wall0
            for o in self.observers:
                o.finish(self, oc)
        finally:
            self.writer.close()
            self.stepper.close()
        return oc
