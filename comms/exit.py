"""Leaving a process that has held a Zenoh session: run its main, then exit without interpreter
finalization.

Finalization races the native threads (Zenoh's, torch's): a thread that wakes into it is unwound and
aborts the process ("FATAL: exception not rethrown", exit -6), and a launcher's SIGTERM can land after the
signal handlers are gone (exit -15). Every entry point that opens a session ends through `run_then_exit`.
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
import traceback
from collections.abc import Callable
from typing import NoReturn


def run_then_exit(main: Callable[[], int | None]) -> NoReturn:
    """Call main(); then atexit handlers (a forgotten Bus's close), flush, and os._exit with its code:
    main's return value, a SystemExit's code (argparse's 2), or 1 after an exception (traceback shown)."""
    code: int = 1
    try:
        try:
            result = main()
            code = 0 if result is None else int(result)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if isinstance(exc.code, str):
                print(exc.code, file=sys.stderr)
        atexit._run_exitfuncs()
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        try:
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)
