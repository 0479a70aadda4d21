"""Simulated-time progress: loops report the simulated seconds they cover to a
process-wide sink, so that a caller several layers up (``magprobe run``'s stage bars)
can show progress inside a stage without threading a callback through every
experiment.  No sink (the default): reporting costs one global lookup."""

from __future__ import annotations

_SINK = [None]
_COMPILE = {"cpu": 0.0, "depth": 0, "t0": 0.0, "installed": False}


def compile_cpu() -> float:
    """Process CPU seconds spent so far in numba compiles (outermost compiles only; cache
    loads are not compiles).  The first call installs the listener and returns 0; the
    counter covers compiles after it."""
    import time
    if not _COMPILE["installed"]:
        from numba.core import event

        class _Timer(event.Listener):
            def on_start(self, ev):
                if _COMPILE["depth"] == 0:
                    _COMPILE["t0"] = time.process_time()
                _COMPILE["depth"] += 1

            def on_end(self, ev):
                _COMPILE["depth"] -= 1
                if _COMPILE["depth"] == 0:
                    _COMPILE["cpu"] += time.process_time() - _COMPILE["t0"]

        event.register("numba:compile", _Timer())
        _COMPILE["installed"] = True
    return float(_COMPILE["cpu"])


def set_sink(sink):
    """Install ``sink(seconds)`` (called with each increment of simulated time, s);
    ``None`` removes it.  Returns the previous sink."""
    if sink is not None and not callable(sink):
        raise TypeError(f"sink: expected a callable or None, got {type(sink).__name__}")
    old, _SINK[0] = _SINK[0], sink
    return old


def active() -> bool:
    """Whether a sink is installed."""
    return _SINK[0] is not None


def advance(seconds) -> None:
    """Report ``seconds`` (s) of simulated time covered (no-op without a sink)."""
    sink = _SINK[0]
    if sink is not None and seconds > 0:
        sink(float(seconds))


class StageCost:
    """What a stage costs: cumulative CPU seconds of its process against the simulated
    seconds it has covered, as piecewise-linear knots measured on a reference run.

    Stages are not uniform: a stage compiles and imports before its first simulated
    second, fits and draws figures after its last, and its experiments cost different
    CPU per simulated second (the global tracker, the full twin, the Hall loop). A knot
    pair with the same simulated time and rising CPU (a plateau) is such work.

    Parameters
    ----------
    sim : sequence of float, s
        Simulated seconds at the knots (non-decreasing, from 0).
    cpu : sequence of float, s
        CPU seconds at the knots (non-decreasing, from 0).
    source : str
        Where the knots were measured (run, date, machine).
    """

    def __init__(self, sim, cpu, source=""):
        import numpy as np
        s, c = np.asarray(sim, float), np.asarray(cpu, float)
        if s.ndim != 1 or s.shape != c.shape or s.size < 2:
            raise ValueError(f"sim, cpu: expected two 1-D sequences of the same length ≥ 2, "
                             f"got shapes {s.shape} and {c.shape}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(c))):
            raise ValueError("sim, cpu: expected finite knots, got NaN or inf")
        if np.any(np.diff(s) < 0) or np.any(np.diff(c) < 0) or s[0] != 0 or c[0] != 0:
            raise ValueError(f"sim, cpu: expected non-decreasing knots from 0, got sim {s}, "
                             f"cpu {c}")
        if c[-1] <= 0:
            raise ValueError(f"cpu: expected a positive total, got {c[-1]}")
        self.sim, self.cpu, self.source = s, c, str(source)

    @property
    def total_sim(self) -> float:
        return float(self.sim[-1])

    @property
    def total_cpu(self) -> float:
        return float(self.cpu[-1])

    def stretched(self, total_sim, source=None) -> StageCost:
        """The same stage run for ``total_sim`` simulated seconds (an estimate): the
        simulated knots and the CPU of the segments that advance simulated time scale by
        ``total_sim / self.total_sim``; plateaus (start-up, fits) keep their CPU."""
        import numpy as np
        f = float(total_sim) / self.total_sim
        if not np.isfinite(f) or f <= 0:
            raise ValueError(f"total_sim: expected a positive number of seconds, got "
                             f"{total_sim}")
        dc = np.diff(self.cpu)
        dc = np.where(np.diff(self.sim) > 0, dc * f, dc)
        return StageCost(self.sim * f, np.concatenate([[0.0], np.cumsum(dc)]),
                         source or f"{self.source}, stretched ×{f:.3g}")

    def span(self, sim) -> tuple[float, float]:
        """Reference CPU seconds (first, last) at which the stage stood at ``sim``: equal
        inside a segment, the ends of the plateau at a repeated knot."""
        import numpy as np
        s, c = self.sim, self.cpu
        if not np.isfinite(sim):
            raise ValueError(f"sim: expected a finite number of seconds, got {sim}")
        x = min(max(float(sim), 0.0), float(s[-1]))
        i = int(np.searchsorted(s, x, "left"))
        j = int(np.searchsorted(s, x, "right"))
        if i < s.size and s[i] == x:
            return float(c[i]), float(c[j - 1])
        lo = float(c[i - 1] + (c[i] - c[i - 1]) * (x - s[i - 1]) / (s[i] - s[i - 1]))
        return lo, lo

    def remaining_cpu(self, sim, cpu, min_fraction=0.05, *, start=None, cpu_at_sim=None,
                      prior=1.0) -> float:
        """CPU seconds left for a run that stands at ``sim`` after ``cpu`` CPU seconds.

        The run's speed against the reference, k (:meth:`speed`), scales the
        reference's remaining CPU.  Inside a plateau (work without simulated time) the
        run's CPU since it reached ``sim`` (``cpu_at_sim``; default: read from the
        cumulative k) counts as progress, up to the plateau's length.

        Parameters
        ----------
        sim, cpu : float, s
            The run's simulated seconds and CPU seconds so far.
        start : (float, float), optional
            The run's (simulated s, CPU s) at its first report with simulated time: k is
            measured on the work after it (None: on the whole CPU).
        cpu_at_sim : float, optional
            The run's CPU when its simulated time reached ``sim``.
        prior : float
            k before it is measurable.
        """
        import numpy as np
        if not np.isfinite(cpu):
            raise ValueError(f"cpu: expected a finite number of seconds, got {cpu}")
        first, last = self.span(sim)
        k = self.speed(sim, cpu if cpu_at_sim is None else cpu_at_sim, start, prior,
                       min_fraction)
        if cpu_at_sim is None:
            done = min(max(cpu / k, first), last)
        else:
            done = min(first + max(float(cpu) - float(cpu_at_sim), 0.0) / k, last)
        return max(k * (self.total_cpu - done), 0.0)

    def speed(self, sim, cpu, start=None, prior=1.0, min_fraction=0.05) -> float:
        """The run's CPU per reference CPU, k, for a run that reached ``sim`` after
        ``cpu`` CPU seconds, clipped to [0.2, 5].

        With ``start`` = (simulated s, CPU s) of the run's first report with simulated
        time, k is measured on the work since then: a stage's first loop block carries
        its start-up (imports, numba compiles or cache loads), which a warm or cold
        cache changes many-fold.  Without ``start``, on the whole CPU.  Until the
        reference had done ``min_fraction`` of the work after that point, k =
        ``prior`` (e.g. the speed the run's other stages showed)."""
        return self.measured_speed(sim, cpu, start, prior, min_fraction)[0]

    def measured_speed(self, sim, cpu, start=None, prior=1.0,
                       min_fraction=0.05) -> tuple[float, bool]:
        """:meth:`speed` and whether it was measured (False: it is ``prior``)."""
        import numpy as np
        first = self.span(sim)[0]
        s0, base = (0.0, 0.0) if start is None else (self.span(start[0])[0], float(start[1]))
        ref = first - s0
        prior = float(prior) if np.isfinite(prior) and prior > 0 else 1.0
        ok = sim > 0 and ref > 0 and ref >= min_fraction * (self.total_cpu - s0) \
            and cpu > base
        k = (cpu - base) / ref if ok else prior
        return min(max(k, 0.2), 5.0), bool(ok)


class EtaClock:
    """The wall seconds left of a stage from its :class:`StageCost` (None: the plain
    rate estimate) and the wall/CPU ratio of the last ``window`` s (the machine's
    current load: 1 on an idle core, more when cores are shared).

    Progress is counted in the stage's *work* CPU seconds: its process CPU less the CPU
    spent compiling (``jit``, numba compiles, when the caller reports them), so that
    neither the machine's load nor a cold compile cache enters the stage's speed.  The
    run's speed against the reference, k, is measured on the work since the stage's
    start when the compile CPU is reported (else since its first report with simulated
    time: its first loop block is where numba compiles or loads its cache).  A burst —
    a segment between two reports that cost at least :attr:`BURST_CPU` CPU s more than
    :attr:`BURST` × k times its reference CPU (a compile nobody reported, an import) —
    moves that origin to its end, so that k is measured on the steady work after it.
    Before k is measurable, ``prior`` (e.g. the speed the run's other stages showed)
    stands in.  Only the shape of the cost model and its relative weights enter once k
    is measured: its absolute CPU seconds cancel.

    ``update(wall, sim, cpu, jit)`` with the stage's elapsed wall s, simulated s, CPU s
    and compile CPU s (None: not known, counted as 0); returns the ETA in s (None before
    any estimate).  ``speed`` holds the last k, ``measured`` whether it was measured
    (not the prior), ``remaining_cpu`` the work CPU s left."""

    #: A segment costing BURST_CPU CPU s more than BURST × k × its reference CPU is a
    #: burst.
    BURST = 4.0
    BURST_CPU = 3.0

    def __init__(self, cost=None, total_sim=None, window=30.0, prior=1.0):
        if cost is not None and not isinstance(cost, StageCost):
            raise TypeError(f"cost: expected a StageCost or None, got {type(cost).__name__}")
        self.cost, self.window, self.prior = cost, float(window), float(prior)
        self.fallback_ratio = 1.0   # wall/CPU while this stage's own is not measurable
        self.total_sim = cost.total_sim if total_sim is None and cost else total_sim
        self._hist = []             # (wall, sim, cpu) samples of the last 4 windows
        self._start = None          # (sim, work CPU) of the origin of the speed measure
        self._at = (0.0, 0.0)       # (sim, work CPU when the simulated time reached it)
        self._last = None           # (sim, work CPU) of the last report with sim time
        self.speed = None
        self._measured = False      # whether the last speed was measured (not the prior)
        self.remaining_cpu = None   # work CPU s left at the last update (None: no estimate)
        self.bursts = 0             # how many times the origin moved past a burst

    @property
    def measured(self) -> bool:
        """Whether ``speed`` was measured on this stage's work (False while it is the
        prior: before its reference did ``min_fraction`` of the work after the first
        report with simulated time)."""
        return self.speed is not None and self._measured

    def load_ratio(self):
        """Wall s per CPU s over the last ``window`` s (None: not measurable yet — fewer
        than two samples with CPU, or no CPU between them)."""
        h = self._hist
        if len(h) < 2:
            return None
        w1, _, c1 = h[-1]
        w0, _, c0 = h[0]
        for w, _, c in h:                      # the latest sample ≥ window s back
            if w1 - w >= self.window:
                w0, c0 = w, c
        if c0 is None or c1 is None:
            return None
        dw, dc = w1 - w0, c1 - c0
        return dw / dc if dc > 1e-3 and dw > 0 else None

    def wall_per_cpu(self) -> float:
        """:meth:`load_ratio`, or ``fallback_ratio`` (e.g. the other running stages'
        ratio; default 1) while it is not measurable."""
        r = self.load_ratio()
        return self.fallback_ratio if r is None else r

    def _origin(self, sim, work, jit_known):
        """Move the speed measure's origin past a burst in the segment ending here.  With
        the compile CPU known the origin is the stage's start (its first block's work is
        work), else the first report with simulated time."""
        if self._start is None:
            if jit_known:
                self._start, self._last = (0.0, 0.0), (0.0, 0.0)
            elif sim > 0:
                self._start = (sim, work)            # the first report with sim time
                return
            else:
                return
        if self._last is not None and sim > self._last[0]:
            ref = self.cost.span(sim)[0] - self.cost.span(self._last[0])[0]
            k = max(self.speed if self.speed is not None else self.prior, 0.2)
            if (work - self._last[1]) - self.BURST * k * ref >= self.BURST_CPU:
                self._start = (sim, work)
                self.bursts += 1

    def update(self, wall, sim, cpu=None, jit=None):
        self._hist.append((float(wall), float(sim), None if cpu is None else float(cpu)))
        while len(self._hist) > 2 and self._hist[1][0] < wall - 4 * self.window:
            self._hist.pop(0)
        if cpu is not None and self.cost is not None:
            sim = float(sim)
            work = float(cpu) - (0.0 if jit is None else float(jit))
            self._origin(sim, work, jit is not None)
            if sim != self._at[0]:
                self._at = (sim, work)
            if sim > 0 and (self._last is None or sim > self._last[0]):
                self._last = (sim, work)
            start = (0.0, 0.0) if self._start is None else self._start
            self.speed, self._measured = self.cost.measured_speed(sim, self._at[1], start,
                                                                  self.prior)
            self.remaining_cpu = self.cost.remaining_cpu(sim, work, start=start,
                                                         cpu_at_sim=self._at[1],
                                                         prior=self.prior)
            return self.remaining_cpu * self.wall_per_cpu()
        if self.total_sim and sim > 0:
            eta = (self.total_sim - sim) * wall / sim
            self.remaining_cpu = eta / self.wall_per_cpu()
            return eta
        return None


def makespan(remaining, order, workers, needs=None, running=()) -> float:
    """CPU seconds until the last of ``remaining``'s stages ends on ``workers`` workers.

    The stages in ``running`` hold a worker each from now; the others start, in
    ``order``, on the first free worker once the stages they ``need`` (name -> names;
    only those in ``remaining`` wait) have ended — the list scheduling of
    :func:`magprobe.experiments.pipeline._run_parallel`.

    Parameters
    ----------
    remaining : dict name -> float
        CPU seconds left per stage (running or not started).
    order : sequence of str
        Start order of the stages not running (names missing from ``remaining`` are
        skipped).
    workers : int
    needs : dict name -> sequence of str, optional
    running : collection of str
    """
    import heapq
    workers = int(workers)
    if workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers}")
    needs = {} if needs is None else needs
    end = {n: float(remaining[n]) for n in running if n in remaining}
    free = sorted(end.values())[-workers:] if len(end) > workers else sorted(end.values())
    free += [0.0] * (workers - len(free))
    heapq.heapify(free)
    queue = [n for n in order if n in remaining and n not in end]
    last = max(free)
    while queue:
        t = heapq.heappop(free)
        known = [n for n in queue
                 if all(d in end or d not in remaining for d in needs.get(n, ()))]
        if not known:                   # a need that is never scheduled: start at once
            known = queue[:1]
        ready_at = {n: max([end.get(d, 0.0) for d in needs.get(n, ())] + [0.0])
                    for n in known}
        now = [n for n in known if ready_at[n] <= t]
        if not now:
            t = min(ready_at.values())
            now = [n for n in known if ready_at[n] <= t]
        n = now[0]
        queue.remove(n)
        end[n] = t + float(remaining[n])
        last = max(last, end[n])
        heapq.heappush(free, end[n])
    return max([last] + list(end.values()))
