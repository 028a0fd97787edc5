"""Progress of long work: a bar on a terminal, nothing anywhere else, and a one-line summary.

Two levels, both optional for the caller:

- a *sweep* bar counts runs (``total`` = jobs of the sweep); runs skipped because they are
  already complete count as done at once;
- below it, a *trial* bar counts the control steps of the batch being simulated (``trial.run``
  calls its callback with the number of steps done so far) or, when batches run in worker
  processes, a *steps* bar counts the trial-steps of all batches (the workers report their
  steps to the process that draws).

Whether a bar is drawn is tqdm's ``disable=None``: only when its stream (stderr by default) is a
terminal, so CI, pipes and submitit jobs (stderr is a log file) stay silent.
``FORAGE_PROGRESS=0`` turns bars off and ``FORAGE_PROGRESS=1`` forces them on; a caller that
runs inside a launcher's job passes ``enable=False`` (forage's task function does so in
multirun mode, where a joblib worker may inherit the terminal). tqdm's own ``TQDM_DISABLE``
does not apply: tqdm reads it as the default of ``disable``, which forage always passes.
``summary`` is the one line that ends a sweep.

Example::

    with progress.sweep(total=len(jobs)) as bar:
        for batch in batches:
            with bar.trial(n_steps, n_trials=len(batch)) as tick:
                trial.run(model, seeds, progress=tick)
            bar.advance(len(batch))
    log.info(progress.summary(done, skipped, failed, roots, wall_s))
"""
from __future__ import annotations

import contextlib
import os
import sys
from typing import Callable, Iterator, Optional, Sequence, TextIO

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

ENV = "FORAGE_PROGRESS"
# Redraw at most this often (seconds): a bar must not slow a step loop down.
MIN_INTERVAL = 0.2


def _bar(total: int, desc: str, unit: str, stream: Optional[TextIO], position: int, leave: bool,
         enable: Optional[bool], **kw) -> tqdm:
    """A tqdm bar; ``enable`` None: ``FORAGE_PROGRESS`` if set, else tqdm decides (terminal or not)."""
    if enable is None:
        enable = {"0": False, "1": True}.get(os.environ.get(ENV, ""))
    if stream is None:  # sys.stderr is None when the process has no stderr
        enable = False
    return tqdm(total=total, desc=desc, unit=unit, file=stream, position=position, leave=leave,
                mininterval=MIN_INTERVAL, dynamic_ncols=True, disable=None if enable is None else not enable, **kw)


def _ticks(bar: tqdm) -> Callable[[int], None]:
    """``tick(steps_done)`` for a bar: absolute counts; a repeated or smaller count adds nothing."""
    seen = [0]

    def tick(steps_done: int) -> None:
        if steps_done > seen[0]:
            bar.update(steps_done - seen[0])
            seen[0] = steps_done

    return tick


@contextlib.contextmanager
def trial(n_steps: int, n_trials: int = 1, stream: Optional[TextIO] = None, position: int = 0,
          leave: bool = False, enable: Optional[bool] = None) -> Iterator[Callable[[int], None]]:
    """A bar over the control steps of one batch of trials.

    Args:
        n_steps: steps of the batch (``Model.n_steps``).
        n_trials: trials simulated together (shown in the label).
        stream: where to draw (default sys.stderr).
        enable: False: never draw; True: always; None: ``FORAGE_PROGRESS``, else on a terminal.

    Yields:
        ``tick(steps_done)``: report the number of steps done so far (monotone, absolute).
    """
    stream = sys.stderr if stream is None else stream
    bar = _bar(n_steps, f"{n_trials} trial{'s' if n_trials != 1 else ''}", "step", stream, position, leave, enable)
    try:
        yield _ticks(bar)
    finally:
        bar.close()


class Sweep:
    """Progress of a sweep: counts runs; hands out the bars drawn below its own bar.

    ``Sweep.off()`` is one that never draws (the default of callers that take a ``Sweep``).
    """

    def __init__(self, total: int, stream: Optional[TextIO] = None, desc: str = "forage sweep",
                 enable: Optional[bool] = None):
        self.stream = sys.stderr if stream is None else stream
        self.total = total
        self.done = 0
        self._bar = _bar(total, desc, "run", self.stream, 0, True, enable)
        self.draw = not self._bar.disable

    @classmethod
    def off(cls, total: int = 0) -> "Sweep":
        return cls(total, enable=False)

    def advance(self, n: int = 1) -> None:
        """``n`` more runs are finished (written, skipped or failed)."""
        self.done += n
        self._bar.update(n)

    def trial(self, n_steps: int, n_trials: int = 1):
        """A trial bar (see ``trial``) on the line below the sweep bar."""
        return trial(n_steps, n_trials, stream=self.stream, position=1, leave=False, enable=self.draw)

    @contextlib.contextmanager
    def steps(self, total: int, desc: str) -> Iterator[Callable[[int], None]]:
        """A bar over ``total`` trial-steps (steps times trials) on the line below the sweep bar,
        for batches simulated elsewhere. Yields ``add(n)``: ``n`` more trial-steps are done."""
        bar = _bar(total, desc, "trial-step", self.stream, 1, False, self.draw, unit_scale=True)
        try:
            yield bar.update
        finally:
            bar.close()

    def close(self) -> None:
        self._bar.close()


@contextlib.contextmanager
def sweep(total: int, stream: Optional[TextIO] = None, desc: str = "forage sweep",
          enable: Optional[bool] = None) -> Iterator[Sweep]:
    """A bar over the runs of a sweep (silent unless ``stream`` is a terminal, or ``enable=False``).

    While the bar is drawn, records of the root logger's console handlers are written above it
    (``tqdm.contrib.logging``) instead of through it.
    """
    s = Sweep(total, stream, desc, enable)
    with contextlib.ExitStack() as stack:
        if s.draw:
            stack.enter_context(logging_redirect_tqdm())
        try:
            yield s
        finally:
            s.close()


def summary(done: int, skipped: int, failed: int, roots: Sequence[str], wall_s: Optional[float] = None) -> str:
    """The one line that ends a sweep: what happened and where the results are.

    Example: ``forage: 20 runs done, 0 skipped (already complete), 0 failed; store: outputs/store; 12.3 s``
    """
    where = ", ".join(str(r) for r in roots) or "(none)"
    took = f"; {wall_s:.1f} s" if wall_s is not None else ""
    return (f"forage: {done} run{'s' if done != 1 else ''} done, {skipped} skipped (already complete), "
            f"{failed} failed; store: {where}{took}")
