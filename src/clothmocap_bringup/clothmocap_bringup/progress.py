"""
Terminal progress of a run.

A bar on stderr when it is a TTY, otherwise a line every N frames on stdout (stderr stays
clean for the one-line errors of the data contract).
"""

import sys
import time


def format_duration(seconds):
    """Return ``m:ss`` (or ``h:mm:ss``) for a duration in seconds; ``--:--`` if unknown."""
    if seconds is None or seconds != seconds or seconds < 0 or seconds == float('inf'):
        return '--:--'
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f'{h}:{m:02d}:{s:02d}' if h else f'{m}:{s:02d}'


class Progress:
    """
    Frames done, frames per second and ETA.

    Parameters
    ----------
    total : int
        Number of frames expected.
    stream : file, optional
        Where the bar goes (default: stderr if it is a TTY).
    every : int
        Without a TTY: print a line every ``every`` frames (and at the end) on ``line_stream``.
    """

    def __init__(self, total, stream=None, every=10, line_stream=None, width=30, label='frames'):
        self.total = max(int(total), 0)
        self.tty = stream if stream is not None else (sys.stderr if sys.stderr.isatty()
                                                      else None)
        self.line_stream = line_stream or sys.stdout
        self.every = max(int(every), 1)
        self.width = width
        self.label = label
        self.done = 0
        self.t0 = None
        self._last_line = 0
        self._last_draw = 0.0

    def start(self):
        """Start the clock (first frame published)."""
        if self.t0 is None:
            self.t0 = time.monotonic()

    def rate(self):
        """Return frames per second so far (0 before two measurements)."""
        if self.t0 is None or self.done == 0:
            return 0.0
        elapsed = time.monotonic() - self.t0
        return self.done / elapsed if elapsed > 0 else 0.0

    def eta(self):
        """Return the estimated seconds left, or None."""
        r = self.rate()
        return (self.total - self.done) / r if r > 0 else None

    def text(self):
        """Return the progress line without the bar."""
        return (f'{self.done}/{self.total} {self.label}  {self.rate():.2f} fps  '
                f'ETA {format_duration(self.eta())}')

    def update(self, done, extra=''):
        """Set the number of frames done and redraw."""
        self.done = done
        self.start()
        if self.tty is not None:
            now = time.monotonic()
            if now - self._last_draw < 0.1 and done < self.total:
                return
            self._last_draw = now
            frac = min(done / self.total, 1.0) if self.total else 1.0
            fill = int(round(frac * self.width))
            bar = '#' * fill + '-' * (self.width - fill)
            self.tty.write(f'\r[{bar}] {self.text()} {extra}'.rstrip() + '\x1b[K')
            self.tty.flush()
        elif done - self._last_line >= self.every or (done >= self.total and
                                                      self._last_line < done):
            self._last_line = done
            print(f'progress: {self.text()} {extra}'.rstrip(), file=self.line_stream,
                  flush=True)

    def close(self):
        """End the bar's line."""
        if self.tty is not None:
            self.tty.write('\n')
            self.tty.flush()
