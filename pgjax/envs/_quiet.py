"""Import mujoco-mjx's optional warp module without its "Failed to import warp" notice.

``mujoco.mjx.warp`` prints (to stdout) that NVIDIA warp is missing whenever it cannot import it;
any other message it prints goes on to stderr.
"""
from __future__ import annotations

import contextlib
import io
import re
import sys

_WARP_ABSENT = re.compile(r"Failed to import (mujoco_)?warp: (No module named '(warp|mujoco_warp)[\w.]*'"
                          r"|import of warp halted; None in sys.modules)")


def import_mjx_quietly() -> None:
    """Import ``mujoco.mjx`` (and its warp shim) once, hiding only the warp-not-installed lines.

    NVIDIA warp itself is kept out of that import even where it is installed (MuJoCo Playground
    brings it): MJX imports it eagerly, which took 2 s of every pgjax command, and pgjax runs MJX's
    jax implementation only (``mujoco.mjx.warp.WARP_INSTALLED`` is then False; ``warp`` stays
    importable afterwards for code that wants it)."""
    if "mujoco.mjx.warp" in sys.modules:
        return
    buf = io.StringIO()
    blocked = "warp" not in sys.modules
    if blocked:
        sys.modules["warp"] = None   # makes `import warp` raise ImportError inside MJX's try
    try:
        with contextlib.redirect_stdout(buf):
            try:
                # deferred: mujoco is heavy and only the MJX envs need it; imported here so that its
                # notice goes into the redirect
                import mujoco.mjx  # noqa: F401
                import mujoco.mjx.warp  # noqa: F401  (deferred with mujoco.mjx, inside the same redirect)
            except ImportError:  # an mjx without the warp shim: nothing to hide
                pass
    finally:
        if blocked and "warp" in sys.modules and sys.modules["warp"] is None:
            del sys.modules["warp"]
    for line in buf.getvalue().splitlines():
        if not _WARP_ABSENT.fullmatch(line.strip()):
            print(line, file=sys.stderr)
