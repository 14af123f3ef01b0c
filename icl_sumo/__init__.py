"""icl_sumo: Interpenetrating Cooperative Localization on SUMO traffic in Ann Arbor.

Importing the package has no side effects (no SUMO_HOME checks, no global RNG).
"""

__version__ = "0.1.0"
