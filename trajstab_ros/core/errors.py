"""The core's exceptions that the compiled build cannot compile: mypyc compiles subclasses of
only a few built-in exceptions (not RuntimeError), so they live in this module, which stays
interpreted (setup.py's COMPILED list does not name it)."""
from __future__ import annotations

from typing import Any

from trajstab_ros.core.validation import Divergence, divergence_message


class LoopDiverged(RuntimeError):
    """The closed loop left the plant's envelope (``validation.check_envelope``): ``run``
    holds the samples before that, ``t`` the time (s) of the state outside, ``divergence``
    which quantity left which limit. Raised by ``reference.run_discrete`` (and importable
    from there)."""

    # ``run`` is a ``core.reference.Run``, not imported here: reference imports this module.
    def __init__(self, t: float, run: Any, divergence: Divergence) -> None:
        super().__init__(divergence_message(t, divergence))
        self.t = t
        self.run = run
        self.divergence = divergence
