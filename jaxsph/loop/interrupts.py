"""Signals that stop a command: Ctrl-C (SIGINT) and SIGTERM (a batch system's stop).

Inside :func:`stop_on_signals` both raise ``KeyboardInterrupt`` in the main thread, and the
signal is remembered (:func:`received`), so that a command can tell a stop from a failure
and exit with the shell's status for it, 128 + the signal's number (:func:`exit_status`:
130 for Ctrl-C, 143 for SIGTERM). A run stopped so raises :class:`jaxsph.driver.Interrupted`,
never a blow-up's error; a calibration stops between its runs' chunks and leaves its file
resumable. A signal whose disposition is "ignore" when the block starts (a command started
with ``&`` from a non-interactive shell ignores SIGINT, ``nohup`` SIGHUP) stays ignored:
that is the user's choice.

The handler also remembers the stop as pending (:func:`pending`): Python drops an exception
raised where it cannot propagate -- a garbage-collection callback (JAX registers one), a
``__del__`` -- and a signal that lands there would be lost, so the run loop asks
:func:`check` after every compiled chunk. :func:`watching` does the same for Ctrl-C during
a run from Python (a notebook, a script), where Python's own handler is in place.

The blocks where a run's state, its outputs and its restart file advance together hold a
signal until their end (:func:`deferred`).
"""
from __future__ import annotations

import contextlib
import signal
import sys
import threading

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: list = []  # the signals that stopped this process's commands, newest last
_pending: list = []  # received and not yet acted on (an exception Python dropped)


def _stop(signum, frame):
    _received.append(signum)
    _pending[:] = [signum]
    raise KeyboardInterrupt


def pending() -> int | None:
    """A stop signal received and not yet acted on (see :func:`check`), or None."""
    return _pending[0] if _pending else None


def check() -> None:
    """Raise KeyboardInterrupt if a stop signal is pending: one whose exception Python dropped
    (raised in a garbage-collection callback or a ``__del__``) still stops the command here."""
    if _pending:
        raise KeyboardInterrupt


def acted_on() -> None:
    """The pending stop has been turned into its result (a run's :class:`jaxsph.driver.Interrupted`)."""
    _pending.clear()


def received() -> int | None:
    """The signal that raised the latest KeyboardInterrupt inside :func:`stop_on_signals`
    (None: none did, e.g. an interrupt raised by code)."""
    return _received[-1] if _received else None


def name(signum: int | None) -> str:
    """'SIGINT (Ctrl-C)', 'SIGTERM', ... for messages."""
    if signum is None:
        return "an interrupt"
    text = signal.Signals(signum).name
    return text + " (Ctrl-C)" if signum == signal.SIGINT else text


def exit_status(signum: int | None) -> int:
    """128 + the signal's number (the shell's status of a command a signal stopped); 130, as
    for Ctrl-C, where no signal is known."""
    return 128 + (signal.SIGINT if signum is None else int(signum))


@contextlib.contextmanager
def stop_on_signals():
    """SIGINT and SIGTERM raise KeyboardInterrupt inside the block (one that is ignored stays
    ignored), :func:`received` says which; the handlers in place before are restored at its end. Outside the main thread,
    where no handler can be set, the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _received.clear()
    _pending.clear()
    old = {}
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, _stop)
    hook = sys.unraisablehook

    def unraisable(info):  # the stop Python dropped is pending, and acted on: no "Exception ignored" trace
        if not (_pending and isinstance(info.exc_value, KeyboardInterrupt)):
            hook(info)

    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        sys.unraisablehook = hook
        for sig, handler in old.items():
            signal.signal(sig, handler)
        _received.clear()
        _pending.clear()


@contextlib.contextmanager
def watching():
    """During a run: where Python's own Ctrl-C handler is in place, Ctrl-C raises
    KeyboardInterrupt as it would and is remembered as pending too (:func:`check`); other
    handlers (a command's :func:`stop_on_signals`, a user's own) are left as they are."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    old = signal.signal(signal.SIGINT, _stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        _received.clear()  # the run's own: a later interrupt is not named by this one
        _pending.clear()


@contextlib.contextmanager
def deferred(resend: bool = True):
    """SIGINT and SIGTERM that arrive inside the block take effect at its end (each re-raised
    to the handler that was in place), so that a run's state, its recorded outputs and its
    restart file are updated together or not at all. ``resend=False``: they are dropped (a
    run that is already stopping writes its files whole, however often Ctrl-C is pressed).
    Outside the main thread (no signal handlers there) the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    old = {sig: signal.signal(sig, lambda signum, frame: pending.append(signum))
           for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(pending) if resend else ():
            signal.raise_signal(sig)
