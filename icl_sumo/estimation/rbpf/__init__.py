"""Fast Rao-Blackwellized particle filters for cooperative map matching (:mod:`.bank`)."""

from .bank import *  # noqa: F401,F403
from .bank import _systematic_draws  # noqa: F401
