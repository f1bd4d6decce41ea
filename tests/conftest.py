"""Settings of the whole test suite."""

from __future__ import annotations

import signal

# A suite started with SIGINT ignored (a background job of a shell without job control, e.g.
# `./.ci/run &` in a script) passes that on to every process it starts, and the interrupt tests
# (tests/compare/test_interrupt.py, tests/formulations/test_interrupts.py, the SIGINT checks of
# tests/formulations/test_threads.py) would find Ctrl-C lost: this process takes it back, and
# the processes it starts inherit Python's own handler.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
