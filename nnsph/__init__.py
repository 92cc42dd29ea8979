"""nnsph: neural-network-driven particle fluid simulation (2D WCSPH, learned and grid solvers).

The public API (`nnsph.api`), imported on first use: ``load_scene``, ``simulate``,
``evaluate``, ``compare`` and ``SimulationFailed``.
"""

__version__ = "0.1.0"
__all__ = ["load_scene", "simulate", "evaluate", "compare", "SimulationFailed"]


def __getattr__(name: str):
    if name in __all__:
        from nnsph import api

        return getattr(api, name)
    raise AttributeError(f"module 'nnsph' has no attribute {name!r}")
