"""The ``ttavo`` console script: Ctrl-C at any moment, and the compilation cache.

:func:`ttavo` is what the ``ttavo`` command and ``python -m ttavo_jax.cli`` run. It
sets up, in this order, before it imports anything heavy (JAX, the commands):

1. the Ctrl-C guard (:class:`Guard`): every SIGINT, at any moment (imports,
   compilation, running, writing), ends the command with exit code 130 and one line
   ``interrupted`` on stderr, with no traceback;
2. XLA's deterministic CPU code (:func:`ttavo_jax.runtime.deterministic_cpu`);
3. JAX's persistent compilation cache
   (:func:`ttavo_jax.runtime.enable_compilation_cache`; off with ``TTAVO_NO_CACHE=1``).

Then it runs :func:`ttavo_jax.cli.main.dispatch`. In-process callers use
:func:`ttavo_jax.cli.main.main` instead, which changes none of this process state.

Why a guard and not Python's default handler. The default handler raises
``KeyboardInterrupt`` wherever the main thread happens to be, and four places go
wrong: inside a garbage-collector callback (jaxlib registers one) or a ``__del__`` the
exception is printed and dropped, so the command goes on as if nothing happened;
inside an import that a C extension started (jaxlib imports NumPy), it is printed as
a traceback; in the middle of a file write it may leave a truncated file (JAX's cache
writes its entries in place); and an exit while XLA's threads still run a computation
may crash the interpreter's teardown (a segmentation fault after ``interrupted``). The
guard therefore raises only outside imports and writes, delivers again what was
dropped, waits for the device work in flight, and ends the process with
:func:`os._exit` after flushing. The price: Ctrl-C takes effect when the import, the
write or the XLA call (a compilation, a chunk) in progress returns.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

EXIT_INTERRUPTED = 130
RETRY_S = 0.05  # how often a deferred or dropped interrupt is delivered again

# Frames during which a KeyboardInterrupt is held back (it is delivered as soon as
# the main thread has left them): whole-file writes, ours and JAX's cache entries,
# and the initialisation of a C extension (one that imports NumPy prints an exception
# raised in that import as a traceback; see _in_extension_init).
_PROTECTED = (
    (os.path.join("ttavo_jax", "io", "atomic.py"), None),
    (os.path.join("jax", "_src", "lru_cache.py"), "put"),
    (os.path.join("jax", "_src", "compiler.py"), "_cache_write"),
)


class Guard:
    """The ``ttavo`` command's SIGINT handling (see the module docstring).

    The first SIGINT sets :attr:`requested` and raises ``KeyboardInterrupt`` in the
    main thread unless it is inside a protected write or in this module's code; a
    watchdog thread then delivers it again every :data:`RETRY_S` until it has been
    raised, and again whenever it was dropped (reported to ``sys.unraisablehook``
    from a gc callback or a ``__del__``). Later SIGINTs are ignored: one Ctrl-C,
    one ``interrupted``.
    """

    def __init__(self) -> None:
        self.requested = False  # a SIGINT came
        self.raised = False  # its KeyboardInterrupt is on its way up
        self.exiting = False  # the command is ending: no more interrupts
        self._watchdog: threading.Thread | None = None
        self._unraisable = sys.unraisablehook

    def install(self) -> Guard:
        signal.signal(signal.SIGINT, self._on_sigint)
        sys.unraisablehook = self._on_unraisable
        return self

    def _on_sigint(self, signum, frame) -> None:
        if self.exiting or self.raised:
            return
        self.requested = True
        if self._watchdog is None:
            self._watchdog = threading.Thread(
                target=self._redeliver, name="ttavo-interrupt", daemon=True
            )
            self._watchdog.start()
        if _protected(frame):
            return  # the watchdog delivers it again
        self.raised = True
        raise KeyboardInterrupt

    def _on_unraisable(self, unraisable) -> None:
        if issubclass(unraisable.exc_type, KeyboardInterrupt):
            self.raised = False  # dropped by a gc callback or __del__: deliver again
            return
        self._unraisable(unraisable)

    def _redeliver(self) -> None:
        import _thread

        while not self.exiting:
            time.sleep(RETRY_S)
            if self.requested and not self.raised and not self.exiting:
                _thread.interrupt_main(signal.SIGINT)

    def finish(self, code: int):
        """End the command: exit code ``code``, or 130 and one line if interrupted."""
        self.exiting = True
        if not self.requested and code != EXIT_INTERRUPTED:
            # The work is done. Python's finalization resets a handler it installed
            # to SIG_DFL (but leaves SIG_IGN), so a Ctrl-C during the teardown would
            # kill the process silently (exit -2): ignore it instead.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            sys.exit(code)
        print("interrupted", file=sys.stderr)
        _wait_for_device_work()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe
                pass
        # No interpreter teardown: nothing of JAX's runtime is destroyed while one of
        # its threads may still use it, and every file is whole already.
        os._exit(EXIT_INTERRUPTED)


def _protected(frame) -> bool:
    """Whether a KeyboardInterrupt must not be raised in ``frame`` now."""
    if frame.f_code.co_filename == __file__:  # the guard itself, or ttavo() ending
        return True
    while frame is not None:
        code = frame.f_code
        for path, name in _PROTECTED:
            if code.co_filename.endswith(path) and name in (None, code.co_name):
                return True
        if _in_extension_init(frame):
            return True
        frame = frame.f_back
    return False


def _in_extension_init(frame) -> bool:
    """Whether ``frame`` is importlib creating or executing a C extension module."""
    code = frame.f_code
    if code.co_filename != "<frozen importlib._bootstrap_external>":
        return False
    if code.co_name not in ("create_module", "exec_module"):
        return False
    return type(frame.f_locals.get("self")).__name__ == "ExtensionFileLoader"


def _wait_for_device_work() -> None:
    """Block until every computation JAX has dispatched is done (if JAX runs)."""
    jax = sys.modules.get("jax")
    if jax is None:
        return
    try:
        from jax._src import xla_bridge

        if not xla_bridge.backends_are_initialized():
            return
        for array in jax.live_arrays():
            try:
                array.block_until_ready()
            except Exception:  # deleted or donated meanwhile
                pass
    except Exception:  # JAX half-imported (interrupted during its import)
        pass


def ttavo() -> None:
    """The ``ttavo`` console script: exits with the command's exit code."""
    guard = Guard().install()
    code = EXIT_INTERRUPTED
    try:
        from ttavo_jax.runtime import deterministic_cpu, enable_compilation_cache

        deterministic_cpu()
        enable_compilation_cache()
        from ttavo_jax.cli.main import dispatch

        code = dispatch(sys.argv[1:])
    except BaseException:
        # KeyboardInterrupt, or whatever a library made of it (an interrupted
        # import, an error of a half-finished operation): one line, exit 130.
        if not guard.requested:
            raise
    guard.finish(code)
