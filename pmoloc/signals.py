"""How a run ends on a signal: every catchable termination signal is Ctrl-C, and the shutdown
itself cannot be interrupted.

* :func:`install` (called by ``run.py`` at the start of every job) makes SIGTERM, SIGHUP (an
  SSH drop, a closed terminal), SIGQUIT, SIGXCPU, SIGUSR1/2 and every other signal whose
  default action ends the process (:data:`TERMINATING`: SIGALRM, SIGVTALRM, SIGPROF, SIGPOLL,
  SIGPWR, the real-time signals, ...) raise :class:`KeyboardInterrupt` in the main thread, as
  SIGINT does: the closed loop ends, the plant vents and closes, every sample recorded so far
  is kept, the MLflow run is marked KILLED. A signal this process inherited as *ignored* stays
  ignored (``nohup python run.py ...`` survives the hangup, as ``nohup`` promises).
* :func:`redeliver_swallowed` (part of :func:`install`): a handler that runs inside a
  finaliser (a ``__del__``, a weakref callback) cannot raise out of it; the signal is sent
  again, to be handled in the code that follows, instead of being printed and lost.
* :func:`shielded` wraps the shutdown (venting, writing ``summary.json``, ending the MLflow
  run): a signal that arrives inside it is recorded, one line says it is absorbed, and the
  block finishes; :attr:`Shield.received` lists what arrived (in every shield entered at the
  time: an outer block sees what an inner one absorbed). A signal handler can only run in the
  main thread, so off the main thread the shield is a no-op.

What no handler can do: SIGKILL and SIGSTOP cannot be caught, and a fault of the process itself
(SIGSEGV, SIGABRT, SIGBUS, ...) ends it at once. After ``kill -9`` nothing of this process runs:
only a board-side watchdog can vent the rig -- see ``WATCHDOG`` in
:mod:`pmoloc.plants.serial_rig` and ``plant.watchdog_ms``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any


def _terminating() -> tuple[int, ...]:
    names = ("SIGTERM", "SIGHUP", "SIGQUIT", "SIGXCPU", "SIGUSR1", "SIGUSR2", "SIGALRM",
             "SIGVTALRM", "SIGPROF", "SIGPOLL", "SIGPWR", "SIGSTKFLT")  # fmt: skip
    found = {int(getattr(signal, n)) for n in names if hasattr(signal, n)}
    if hasattr(signal, "SIGRTMIN"):  # default action: terminate
        found.update(range(signal.SIGRTMIN, signal.SIGRTMAX + 1))
    return tuple(sorted(found))


#: the signals that end a run like Ctrl-C (those that exist on this platform)
TERMINATING = _terminating()
#: how long after a finaliser swallowed a Ctrl-C its signal is sent again (s): time for the
#: unraisable-exception hook to return
REDELIVER_S = 0.05
_active: list[Shield] = []  # the shields entered in the main thread, innermost last


def signal_name(signum: int) -> str:
    """``15`` -> ``"SIGTERM"``; ``signal.SIGRTMIN + 2`` -> ``"SIGRTMIN+2"``."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        if hasattr(signal, "SIGRTMIN") and signal.SIGRTMIN < signum < signal.SIGRTMAX:
            return f"SIGRTMIN+{signum - signal.SIGRTMIN}"
        return f"signal {signum}"


def ctrl_c(signum: int) -> KeyboardInterrupt:
    """The :class:`KeyboardInterrupt` a handler raises for ``signum`` (its message the
    signal's name); it carries ``signum``, for :func:`redeliver_swallowed`."""
    exc = KeyboardInterrupt(signal_name(signum))
    exc.signum = signum  # type: ignore[attr-defined]
    return exc


def _interrupt(signum: int, frame: Any) -> None:
    if not _active:
        raise ctrl_c(signum)
    _absorb(signal_name(signum))


def _redeliver(unraisable: Any, previous: Any) -> None:
    exc = unraisable.exc_value
    if not isinstance(exc, KeyboardInterrupt) or not _in_main_thread():  # handlers run there
        previous(unraisable)
        return
    # sent again from another thread, once this hook has returned: the main thread's handler
    # then runs at a bytecode of the code that follows (a signal raised here would be handled
    # here, and lost again); should it land in this hook all the same, it is sent once more
    signum = getattr(exc, "signum", signal.SIGINT)
    while True:
        try:
            timer = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum))
            timer.daemon = True
            timer.start()
            return
        except KeyboardInterrupt:
            continue


def redeliver_swallowed() -> None:
    """Make a signal's Ctrl-C that Python would swallow reach the code that runs next.

    A handler runs between two bytecodes of whatever the main thread executes, and that can
    be a finaliser: a ``__del__``, a weakref callback (the import system's module locks have
    one). An exception cannot leave a finaliser: Python prints it ("Exception ignored in
    ...") and goes on, and the Ctrl-C is lost -- the run would go on, the rig would not vent.
    This sets ``sys.unraisablehook`` (chained to the one it finds) so that such a
    :class:`KeyboardInterrupt` is not printed but its signal sent again, from another thread,
    to be handled outside the finaliser; any other exception goes to the previous hook.
    Idempotent.
    """
    previous = sys.unraisablehook
    if getattr(previous, "redelivers_ctrl_c", False):
        return

    def hook(unraisable: Any) -> None:
        _redeliver(unraisable, previous)

    hook.redelivers_ctrl_c = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def _absorb(name: str) -> None:
    """Inside a shutdown: record ``name`` in every shield entered, say so in one line."""
    for shield in _active:
        shield.received.append(name)
    line = f"{name} received while {_active[-1].what}: finishing that first\n"
    try:
        sys.stderr.write(line)
        sys.stderr.flush()
    except (RuntimeError, OSError, ValueError):  # the signal interrupted a write to stderr
        with contextlib.suppress(OSError):
            os.write(2, line.encode(errors="replace"))


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def install() -> None:
    """Make every signal of :data:`TERMINATING` behave as Ctrl-C, except those inherited as
    ignored, and none of them (nor Ctrl-C itself) be lost in a finaliser
    (:func:`redeliver_swallowed`). Idempotent; main thread only (elsewhere nothing happens:
    Python delivers signals to the main thread)."""
    if not _in_main_thread():
        return
    redeliver_swallowed()
    for signum in TERMINATING:
        with contextlib.suppress(ValueError, OSError):
            if signal.getsignal(signum) != signal.SIG_IGN:
                signal.signal(signum, _interrupt)


@dataclass(eq=False)  # one shield is one block: compared by identity
class Shield:
    """What arrived while a :func:`shielded` block ran.

    Attributes:
        what: what the block does (``"venting the rig"``).
        received: the names of the signals absorbed, in order (``["SIGINT"]``).
    """

    what: str
    received: list[str] = field(default_factory=list)


@contextlib.contextmanager
def shielded(what: str = "shutting down") -> Iterator[Shield]:
    """Run the block with SIGINT and :data:`TERMINATING` absorbed (see the module docstring).

    On leaving, the previous handlers are restored (a signal arriving from then on is theirs).
    Nested blocks are fine: the innermost prints the line, every one records the signal.

    Args:
        what: what the block does, for the one line printed when a signal is absorbed
            (``"venting the rig"``, ``"saving the results"``).
    """
    shield = Shield(what)
    if not _in_main_thread():
        yield shield
        return
    previous: dict[int, Any] = {}
    while True:  # set up; a signal that lands during the set-up is absorbed as well
        try:
            if shield not in _active:
                _active.append(shield)
            for signum in (signal.SIGINT, *TERMINATING):
                if signum not in previous:
                    with contextlib.suppress(ValueError, OSError):
                        previous[signum] = signal.signal(signum, _interrupt)
            break
        except KeyboardInterrupt as exc:  # from a handler not swapped yet
            _absorb(str(exc) or "SIGINT")
    try:
        yield shield
    finally:
        try:
            for signum, handler in previous.items():
                if handler is not None:  # None: set outside Python, cannot be put back
                    signal.signal(signum, handler)
        finally:  # a signal from a handler already put back is the caller's
            _active.remove(shield)
