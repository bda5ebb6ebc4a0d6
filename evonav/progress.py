"""Live progress of a running stage: one line, updated in place, in the terminal and the notebook.

What the line says: the stage, where it is (round / generation / run i of n), how much of it is
done (env-steps for training stages, else units), the elapsed time and tqdm's estimate of the
time left (from the average rate so far), and what is running now::

    stage2 round 2/4:  37%|######          | 474k/1.28M env-steps [05:12<08:50] training s2-r01-c03-seed0, s2-r01-c04-seed0; 3/8 done

Where it goes:

* **terminal**: a tqdm bar on stderr. Inside a Jupyter kernel (``dvc repro`` runs every notebook
  through papermill) ``sys.stderr`` is the notebook's; the bar is written to the kernel process's
  original stderr instead, which papermill shares with the terminal, so it is seen live in the
  terminal and never enters the saved notebook (in an interactive JupyterLab session that stream
  is the server's console; ``EVONAV_PROGRESS=notebook`` keeps the line to the notebook). When
  that stream is not a terminal (a log file), a plain line is written at each new round or
  generation and at most once a minute otherwise, not a stream of carriage returns.
* The time left is tqdm's estimate from the average rate so far: of env-steps in training stages
  (evaluation and LLM time between trainings are not counted separately), of rounds or
  generations otherwise.
* **notebook**: inside a kernel, the running cell gets one text output that is replaced in place
  (an IPython display handle) every ~10 s, ending with the stage's final line.

``EVONAV_PROGRESS`` = ``auto`` (default: both where they apply) | ``terminal`` | ``notebook`` |
``off``. Hooks (a line each in the search loops and the run record): :func:`begin` / :func:`end`
(a stage starts / ends), :func:`update` (position in rounds, generations...), :func:`note` (what
runs now), :func:`trainings` (env-steps of a batch of trainings, read while they run from each
training's SB3 ``progress.csv``). None of them ever raises: progress must not break a stage.
"""

from __future__ import annotations

import io
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

#: Seconds between terminal refreshes (TTY) / plain lines (not a TTY) / notebook updates.
TTY_INTERVAL, LOG_INTERVAL, NOTEBOOK_INTERVAL = 1.0, 60.0, 10.0
#: Seconds between reads of the running trainings' SB3 progress files.
POLL_INTERVAL = 2.0
_lock = threading.RLock()
_current: "_Bar | None" = None


def _mode() -> str:
    m = os.environ.get("EVONAV_PROGRESS", "auto").strip().lower()
    return m if m in ("auto", "terminal", "notebook", "off") else "auto"


def _kernel():
    """The running IPython kernel's shell, or None outside a kernel."""
    if "ipykernel" not in sys.modules:
        return None
    try:
        from IPython import get_ipython

        ip = get_ipython()
        return ip if ip is not None and hasattr(ip, "kernel") else None
    except Exception:  # noqa: BLE001
        return None


def _terminal_stream(in_kernel: bool) -> tuple[Any, bool, bool]:
    """(stream, is_tty, ours_to_close) for the terminal line; in a kernel its original stderr
    (see the module docstring)."""
    if in_kernel:
        fd = getattr(sys.stderr, "_original_stdstream_copy", None)
        if isinstance(fd, int):
            stream = os.fdopen(os.dup(fd), "w", buffering=1, encoding="utf-8", errors="replace")
            return stream, os.isatty(fd), True
        return None, False, False
    stream = sys.stderr
    try:
        return stream, stream.isatty(), False
    except (AttributeError, ValueError):
        return stream, False, False


def _si(x: float) -> str:
    """Compact count: 950, 12.3k, 474k, 1.28M."""
    x = float(x)
    for div, suf in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            v = x / div
            return f"{v:.3g}{suf}"
    return f"{x:.0f}"


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


class _Bar:
    """The progress line of one stage (one tqdm meter feeding the terminal and the notebook)."""

    def __init__(self, stage: str) -> None:
        from tqdm import tqdm

        self.stage = stage
        self.t0 = time.time()
        self.what, self.done, self.total = "", 0, 0
        self.unit = ""
        self.note = ""
        self.trackers: list[TrainingTracker] = []
        self.closed = False
        mode = _mode()
        in_kernel = _kernel() is not None
        self.stream, self.tty, self.owned = (None, False, False)
        if mode in ("auto", "terminal"):
            self.stream, self.tty, self.owned = _terminal_stream(in_kernel)
        self.handle = None
        if in_kernel and mode in ("auto", "notebook"):
            try:
                from IPython.display import Pretty, display

                self.handle = display(Pretty(f"{stage}: starting"), display_id=True)
            except Exception:  # noqa: BLE001
                self.handle = None
        # the meter only formats (elapsed, rate, time left); writing is ours
        from tqdm.utils import _supports_unicode

        unicode = self.stream is not None and _supports_unicode(self.stream)
        self.meter = tqdm(total=1, file=io.StringIO(), leave=False, unit_scale=True, smoothing=0,
                          mininterval=0, ncols=None, ascii=not unicode)
        self.last_term = self.last_log = self.last_nb = 0.0
        if self.stream is not None and in_kernel and self.tty:
            self._write("\n")  # keep papermill's "Executing" bar on its own line

    # ---------------------------------------------------------------- formatting
    def line(self) -> str:
        m = self.meter
        pos = f"{self.what} {min(self.done + 1, self.total)}/{self.total}" if self.total else ""
        desc = f"{self.stage} {pos}".strip()
        if self.unit:
            m.bar_format = ("{desc}: {percentage:3.0f}%|{bar:16}| " + _si(m.n) + "/" + _si(m.total)
                            + " " + self.unit + " [{elapsed}<{remaining}]")
        else:
            m.bar_format = "{desc}: {percentage:3.0f}%|{bar:16}| [{elapsed}<{remaining}]"
        m.desc = desc
        text = m.format_meter(**{**m.format_dict, "prefix": desc})
        note = self.note if len(self.note) <= 90 else self.note[:87] + "..."
        return f"{text} {note}".rstrip()

    def _write(self, s: str) -> None:
        try:
            self.stream.write(s)
            self.stream.flush()
        except (OSError, ValueError):
            self.stream = None

    def show(self, force: bool = False, milestone: bool = False) -> None:
        """Refresh the outputs (rate-limited unless ``force``; a log file gets a line only at a
        ``milestone`` (new round / generation) or once a minute)."""
        now = time.time()
        text = None
        if self.stream is not None:
            if self.tty and (force or now - self.last_term >= TTY_INTERVAL):
                text = self.line()
                self._write("\r" + text.ljust(getattr(self, "_width", 0)))
                self._width = len(text)
                self.last_term = now
            elif not self.tty and (milestone or now - self.last_log >= LOG_INTERVAL):
                text = self.line()
                self._write(text + "\n")
                self.last_log = now
        if self.handle is not None and (force or now - self.last_nb >= NOTEBOOK_INTERVAL):
            try:
                from IPython.display import Pretty

                self.handle.update(Pretty(text or self.line()))
            except Exception:  # noqa: BLE001
                self.handle = None
            self.last_nb = now

    def set_position(self, n: float, total: float) -> None:
        self.meter.total = max(float(total), 1e-9)
        self.meter.n = min(float(n), self.meter.total)

    def finish(self, status: str) -> None:
        if self.closed:
            return
        self.closed = True
        for t in self.trackers:
            t._stop.set()
        self.trackers.clear()
        wall = _fmt_s(time.time() - self.t0)
        extra = f", {_si(self.meter.n)} {self.unit}" if self.unit else ""
        where = f", {self.total} {self.what}s" if self.total and self.what else ""
        final = (f"{self.stage}: done in {wall}{where}{extra}" if status == "ok"
                 else f"{self.stage}: {status} after {wall}")
        if self.stream is not None:
            pad = " " * max(0, getattr(self, "_width", 0) - len(final))
            self._write(("\r" if self.tty else "") + final + pad + "\n")
            if self.owned:
                try:
                    self.stream.close()
                except OSError:
                    pass
        if self.handle is not None:
            try:
                from IPython.display import Pretty

                self.handle.update(Pretty(final))
            except Exception:  # noqa: BLE001
                pass
        self.meter.close()


def _bar(stage: str) -> _Bar | None:
    """The current stage's bar (started for ``stage`` if none is running); None when off."""
    global _current
    if _mode() == "off":
        return None
    if _current is None:
        _current = _Bar(stage)
    return _current


def begin(stage: str) -> None:
    """A stage starts (the run record's ``start_run``)."""
    global _current
    try:
        with _lock:
            if _current is not None:
                _current.finish("ok")
                _current = None
            _bar(stage)
    except Exception:  # noqa: BLE001
        _current = None


def end(stage: str | None = None, status: str = "ok") -> None:
    """The stage ends: print its final line (done in ..., or the failure) and stop the line."""
    global _current
    try:
        with _lock:
            if _current is not None:
                _current.finish("ok" if status == "ok" else "failed")
    except Exception:  # noqa: BLE001
        pass
    finally:
        _current = None


def update(stage: str, what: str, done: int, total: int, note: str | None = None) -> None:
    """``stage`` has finished ``done`` of ``total`` ``what``s (rounds, generations, runs)."""
    try:
        with _lock:
            b = _bar(stage)
            if b is None:
                return
            b.what, b.done, b.total = what, int(done), int(total)
            if note is not None:
                b.note = note
            if not b.unit:  # count mode; env-step mode is driven by the trainings tracker
                b.set_position(done, total)
            b.show(force=True, milestone=True)
    except Exception:  # noqa: BLE001
        pass


def note(text: str) -> None:
    """What the current stage is doing right now (shown after the bar)."""
    try:
        with _lock:
            if _current is not None:
                _current.note = str(text)
                _current.show()
    except Exception:  # noqa: BLE001
        pass


#: Largest SB3 ``progress.csv`` the progress line reads (a worker writes it; only its tail is read).
SB3_PROGRESS_MAX_BYTES = 1 << 30


def _sb3_timesteps(path: Path) -> int:
    """Last ``time/total_timesteps`` in an SB3 ``progress.csv`` (0 when absent / unreadable).

    The file is written by a training worker, so it is read as untrusted data
    (:mod:`evonav.untrusted`): no symlink followed (``sb3/`` or the file), a FIFO or device is
    refused without blocking, at most the header line and the last 16 kB are read."""
    from evonav.untrusted import open_under

    try:
        p = Path(path)
        fd = open_under(p.parent.parent, Path(p.parent.name) / p.name, SB3_PROGRESS_MAX_BYTES)
    except (OSError, ValueError):
        return 0
    try:
        size = os.fstat(fd).st_size
        header = os.pread(fd, 4096, 0).split(b"\n", 1)[0].decode(errors="replace").strip()
        header_cells = header.split(",")
        col = header_cells.index("time/total_timesteps")
        tail = os.pread(fd, 16384, max(0, size - 16384))
        lines = tail.decode(errors="replace").strip().splitlines()
        for ln in reversed(lines[1:] if size <= 16384 else lines):
            cells = ln.split(",")
            if len(cells) == len(header_cells) and cells[col]:
                return int(float(cells[col]))
    except (OSError, ValueError, IndexError, OverflowError):
        pass
    finally:
        os.close(fd)
    return 0


class TrainingTracker:
    """Env-steps of one :func:`evonav.rl.workers.run_trainings` call, shown on the stage's line.

    Finished trainings count their ``env_steps``; running ones (those whose ``outdir`` exists) the
    last ``time/total_timesteps`` of ``<task.outdir>/sb3/progress.csv`` (read every
    ``POLL_INTERVAL`` s by a daemon thread; SB3 writes it at every log point).
    """

    def __init__(self, tasks: Sequence[Any], todo: Sequence[Any]) -> None:
        self.todo = list(todo)
        todo_ids = {t.task_id for t in self.todo}
        self.per_call = float(sum(int(t.steps) for t in tasks)) or 1.0
        self.cached = float(sum(int(t.steps) for t in tasks if t.task_id not in todo_ids))
        self.finished: dict[str, float] = {}
        self.n_tasks = len(tasks)
        self._stop = threading.Event()
        with _lock:
            self.owns_bar = _current is None
            self.bar = _bar("trainings")
            if self.bar is None:
                return
            b = self.bar
            b.trackers.append(self)
            rounds_left = max(1, b.total - b.done) if b.total else 1
            self.base = b.done * self.per_call if b.total else 0.0
            self.grand_total = self.base + rounds_left * self.per_call
            if not b.unit:  # first trainings of this stage: the rate counts from here
                b.unit = "env-steps"
                b.meter.initial = self.base + self.cached
                b.meter.start_t = b.meter._time()
        self._refresh(force=True)
        if self.todo:
            threading.Thread(target=self._poll, name="evonav-progress", daemon=True).start()

    def _refresh(self, force: bool = False) -> None:
        if self.bar is None:
            return
        running, steps = [], self.cached + sum(self.finished.values())
        for t in self.todo:
            if t.task_id in self.finished:
                continue
            s = _sb3_timesteps(Path(t.outdir) / "sb3" / "progress.csv")
            if s > 0 or Path(t.outdir).is_dir():  # a training makes its folder when it starts
                running.append(t.task_id)
            steps += min(s, int(t.steps))
        done = len(self.finished) + (self.n_tasks - len(self.todo))
        with _lock:
            if self.bar is not _current:
                return
            self.bar.set_position(self.base + steps, self.grand_total)
            if running:
                more = f" +{len(running) - 2}" if len(running) > 2 else ""
                head = "training " + ", ".join(running[:2]) + more
            else:
                head = "trainings finished" if done >= self.n_tasks else "starting trainings"
            self.bar.note = f"{head}; {done}/{self.n_tasks} done"
            self.bar.show(force=force)

    def _poll(self) -> None:
        while not self._stop.wait(POLL_INTERVAL):
            try:
                self._refresh()
            except Exception:  # noqa: BLE001
                pass

    def done(self, task: Any, result: Any) -> None:
        """A training finished (successfully or not): count its env-steps."""
        try:
            self.finished[task.task_id] = float(min(int(getattr(result, "env_steps", 0) or 0),
                                                    int(task.steps)) or 0)
            self._refresh(force=True)
        except Exception:  # noqa: BLE001
            pass

    def close(self) -> None:
        """Stop polling (the call's trainings are all done or the call failed); a line this
        tracker started itself (no stage around it) ends here."""
        self._stop.set()
        try:
            with _lock:
                if self.bar is not None and self in self.bar.trackers:
                    self.bar.trackers.remove(self)
                    if self.owns_bar and self.bar is _current:
                        end()
        except Exception:  # noqa: BLE001
            pass


class _NullTracker:
    def done(self, task: Any, result: Any) -> None:
        return None

    def close(self) -> None:
        return None


def trainings(tasks: Sequence[Any], todo: Sequence[Any]) -> TrainingTracker | _NullTracker:
    """Track a batch of trainings (``tasks``, of which ``todo`` still have to run)."""
    try:
        return TrainingTracker(tasks, todo)
    except Exception:  # noqa: BLE001
        return _NullTracker()


__all__ = ["begin", "end", "update", "note", "trainings", "TrainingTracker"]
