"""Ctrl-C in the `vsexp` program: one line and exit 130 at any moment, never a traceback.

Imported first by `vsexp.cli`: when this process is the program itself (the `vsexp` script, or
`python -m vsexp.cli`), a Ctrl-C while Python is still importing the command line ends it at
once. `vsexp.cli` then hands over to `interrupt_once` for the command's run, and back to
`interrupted_now` once the command is done. Imported in any other process (a test, a notebook),
it changes nothing.
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Any


def is_program() -> bool:
    """Whether this process is the `vsexp` program (not a host that imported the CLI)."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    script = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return (spec is not None and spec.name == "vsexp.cli") or script in ("vsexp", "vsexp.exe")


def interrupted_now(signum: int, frame: Any) -> None:
    """SIGINT where there is nothing to clean up (before the command starts, after it ends)."""
    os.write(2, b"interrupted\n")
    os._exit(130)


def interrupt_once(signum: int, frame: Any) -> None:
    """SIGINT during the command: the first raises KeyboardInterrupt; later ones are ignored,
    so the clean-up it starts (stopping workers, recording the run) runs to its end."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


if is_program():
    signal.signal(signal.SIGINT, interrupted_now)
