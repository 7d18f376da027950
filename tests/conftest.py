import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def ctrl_c(child, timeout: float = 8.0):
    """Send Ctrl-C to a child process and collect its output; a child that
    hangs is killed (and the caller's assertions then fail)."""
    import signal
    try:
        child.send_signal(signal.SIGINT)
        return child.communicate(timeout=timeout)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
