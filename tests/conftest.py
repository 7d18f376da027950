import signal
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# A suite started as a background job of a non-interactive shell inherits
# SIGINT ignored, and an ignored signal stays ignored across exec: every child
# the Ctrl-C tests start would then never see their Ctrl-C. A handled signal
# is reset to its default on exec, so the children behave as from a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def ctrl_c(child, timeout: float = 8.0):
    """Send Ctrl-C to a child process and collect its output; a child that
    hangs is killed (and the caller's assertions then fail)."""
    try:
        child.send_signal(signal.SIGINT)
        return child.communicate(timeout=timeout)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
