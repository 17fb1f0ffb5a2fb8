"""wellcomposed: find and repair the critical configurations of 3D segmentations.

A binary image is *well-composed* when the faces between its foreground and background voxels
form a 2-manifold; it fails exactly where a critical configuration C1 (2x2 square) or C2
(2x2x2 cube) sits. See docs/algorithm.md.

>>> import numpy as np, wellcomposed as wc
>>> mask = np.array([[1, 0], [0, 1]], bool)
>>> wc.count_critical(mask)
CriticalCounts(c1=1, c2=0)
>>> wc.is_well_composed(wc.repair(mask, seed=1).image)
True
"""

from ._cache import configure as _configure_cache

_configure_cache()  # before numba compiles: a read-only install caches in the user's cache dir

from .detection import (
    CriticalCounts,
    CriticalLabelSites,
    CriticalSites,
    LabelCounts,
    count_critical,
    count_critical_labels,
    find_critical,
    find_critical_labels,
    is_well_composed,
)
from .mesh import NotWellComposedError, Surface, surface, surfaces, write_surface
from .metrics import hausdorff, pwcd
from .topology import LabelTopology, topology
from .repair import (
    METHODS,
    RepairCancelled,
    RepairImpossible,
    RepairResult,
    RepairStats,
    repair,
    repair_labels,
)

__version__ = "0.1.0"

__all__ = [
    "CriticalCounts",
    "CriticalLabelSites",
    "CriticalSites",
    "LabelCounts",
    "LabelTopology",
    "METHODS",
    "NotWellComposedError",
    "RepairCancelled",
    "RepairImpossible",
    "RepairResult",
    "RepairStats",
    "Surface",
    "count_critical",
    "count_critical_labels",
    "find_critical",
    "find_critical_labels",
    "hausdorff",
    "is_well_composed",
    "pwcd",
    "repair",
    "repair_labels",
    "surface",
    "surfaces",
    "topology",
    "write_surface",
]
