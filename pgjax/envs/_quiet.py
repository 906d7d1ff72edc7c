"""Import mujoco-mjx's optional warp module without its "Failed to import warp" notice.

``mujoco.mjx.warp`` prints (to stdout) that NVIDIA warp is missing whenever it is not installed,
which it never is for a CPU install; any other message it prints goes on to stderr.
"""
from __future__ import annotations

import contextlib
import io
import re
import sys

_WARP_ABSENT = re.compile(r"Failed to import (mujoco_)?warp: No module named '(warp|mujoco_warp)[\w.]*'")


def import_mjx_quietly() -> None:
    """Import ``mujoco.mjx`` (and its warp shim) once, hiding only the warp-not-installed lines."""
    if "mujoco.mjx.warp" in sys.modules:
        return
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            # deferred: mujoco is heavy and only the MJX envs need it; imported here so that its
            # notice goes into the redirect
            import mujoco.mjx  # noqa: F401
            import mujoco.mjx.warp  # noqa: F401  (deferred with mujoco.mjx, inside the same redirect)
        except ImportError:  # an mjx without the warp shim: nothing to hide
            pass
    for line in buf.getvalue().splitlines():
        if not _WARP_ABSENT.fullmatch(line.strip()):
            print(line, file=sys.stderr)
