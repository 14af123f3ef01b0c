"""icl_sumo: Interpenetrating Cooperative Localization on SUMO traffic in Ann Arbor.

Importing the package has no side effects (no SUMO_HOME checks, no global RNG) and
imports nothing else: the Python API (:mod:`icl_sumo.api`) is re-exported here on first
use, e.g. ``icl_sumo.run("scenarios/crossroad4", duration_s=10)``.
"""

__version__ = "0.1.0"

_API = ("RunResult", "StudyResult", "SweepResult", "load_scenario", "read_run", "read_study", "read_sweep", "run",
        "study", "sweep", "write_report")

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    """The API's names, imported from :mod:`icl_sumo.api` when first asked for."""
    if name in _API:
        from . import api

        value = getattr(api, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'icl_sumo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
