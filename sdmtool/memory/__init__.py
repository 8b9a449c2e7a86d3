"""The Sparse Distributed Memory: hard locations, storage kinds, distance kernels, placement.

``SDM`` and its errors load on first use: ``sdm.py`` loads numba (seconds), and the light
modules that only need the designs' constants (the recipe checks, the family report) import
``sdmtool.memory.activation``, which needs numpy alone.
"""

_FROM_SDM = ("SDM", "EmptyMemoryError", "MemoryParameterError", "Recall")
__all__ = list(_FROM_SDM)


def __getattr__(name: str):
    if name in _FROM_SDM:
        from sdmtool.memory import sdm

        return getattr(sdm, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
