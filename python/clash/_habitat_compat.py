"""Lets habitat-lab 0.3 import without habitat-sim.

habitat-lab 0.3.320260507 from PyPI installs without habitat-sim but does not import without
it. ``import habitat`` reaches, unconditionally:

- ``habitat.sims.habitat_simulator.object_state_machine`` (``ObjectStateMachine``; imports
  ``magnum`` and ``habitat_sim``), from ``habitat/sims/habitat_simulator/__init__.py``;
- ``habitat.core.batch_rendering.env_batch_renderer`` (``EnvBatchRenderer``; imports
  ``magnum`` and ``habitat_sim``), from ``habitat/core/vector_env.py``;
- ``habitat.tasks.rearrange.rearrange_sim`` (for its ``add_perf_timing_func`` decorator;
  imports ``habitat_sim``), from ``habitat/core/environments.py`` and ``habitat/gym``;
- the rearrangement tasks' registration (``_try_register_rearrange_task``, whose modules
  import ``habitat_sim``), from ``habitat/tasks/registration.py``.

None of them is used by the VLN task, its dataset reader, its measures or ``Benchmark``.
When habitat-sim is not installed (and only then), :func:`install` puts placeholders for
exactly these into ``sys.modules`` before habitat is imported, and for ``magnum``:

- ``ObjectStateMachine`` and ``EnvBatchRenderer`` raise ``ImportError`` naming habitat-sim
  when built; every ``magnum`` name raises it when called;
- ``add_perf_timing_func`` is a pass-through decorator: habitat's own wrapper calls the
  method unchanged for a simulator without ``add_perf_timing`` (``ClashSim`` has none), so
  nothing changes but the missing rearrangement-simulator timing;
- the rearrangement tasks are not registered (``make_task("RearrangeEmptyTask-v0")`` fails as
  for any unknown task).

habitat-lab's own check for habitat-sim (``_try_register_habitat_sim``) still registers
``Sim-v0`` as the simulator that raises habitat-sim's ``ImportError``. :data:`PLACEHOLDERS`
lists what was replaced.
"""

from __future__ import annotations

import functools
import importlib.util
import sys
import types
from typing import Optional

#: The module names replaced in this process, for tests and bug reports.
PLACEHOLDERS: list = []


class _Missing:
    """Stands for any name of a module that is not installed: usable in annotations and
    attribute chains, an ``ImportError`` when called."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str) -> "_Missing":
        if attr.startswith("__"):
            raise AttributeError(attr)
        return _Missing(f"{self._name}.{attr}")

    def __call__(self, *args, **kwargs):
        raise ImportError(f"{self._name} needs habitat-sim's magnum, which is not installed")

    def __getitem__(self, item) -> "_Missing":
        return self

    def __or__(self, other):
        return self

    __ror__ = __or__


def _module(name: str, **attrs) -> types.ModuleType:
    m = types.ModuleType(name)
    m.__doc__ = "Placeholder (clash._habitat_compat): habitat-sim is not installed."
    for k, v in attrs.items():
        setattr(m, k, v)
    sys.modules[name] = m
    PLACEHOLDERS.append(name)
    return m


def _needs_habitat_sim(what: str):
    class Placeholder:
        __doc__ = f"Placeholder: {what} needs habitat-sim, which is not installed."

        def __init__(self, *args, **kwargs):
            raise ImportError(f"habitat's {what} needs habitat-sim, which is not installed")

    Placeholder.__name__ = what
    return Placeholder


def add_perf_timing_func(name: Optional[str] = None):
    """habitat's perf-timing decorator as it behaves for a simulator without
    ``add_perf_timing``: the method, unchanged."""

    def decorate(f):
        @functools.wraps(f)
        def wrapper(self, *args, **kwargs):
            return f(self, *args, **kwargs)

        return wrapper

    return decorate


def _graphics_magnum() -> bool:
    # PyPI's `magnum` is OpenStack Magnum, not the Magnum graphics bindings habitat-sim ships.
    if importlib.util.find_spec("magnum") is None:
        return False
    try:
        import magnum

        return hasattr(magnum, "Vector3")
    except Exception:
        return False


def install() -> None:
    """Install the placeholders, unless habitat is already imported or habitat-sim exists."""
    if "habitat" in sys.modules or importlib.util.find_spec("habitat_sim") is not None:
        return
    if not _graphics_magnum():
        m = _module("magnum")
        m.__getattr__ = lambda attr: _Missing(f"magnum.{attr}")  # PEP 562
    _module("habitat.sims.habitat_simulator.object_state_machine",
            ObjectStateMachine=_needs_habitat_sim("ObjectStateMachine"))
    _module("habitat.core.batch_rendering.env_batch_renderer",
            EnvBatchRenderer=_needs_habitat_sim("EnvBatchRenderer"))
    rearrange = _module("habitat.tasks.rearrange", _try_register_rearrange_task=lambda: None)
    rearrange.__path__ = []  # a package whose submodules are the placeholders below
    _module("habitat.tasks.rearrange.rearrange_sim", add_perf_timing_func=add_perf_timing_func)
