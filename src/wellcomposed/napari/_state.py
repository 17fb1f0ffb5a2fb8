"""The plain records of the widget's state (no Qt, no napari): a label of the importance list,
the form's settings, the parameters a preview depends on, the data token, a finished preview
and the sites of a Find, each with what it was computed from. :class:`._model.Session` holds and
changes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from psygnal import evented

import wellcomposed as wc

from wellcomposed._labels import order_values

__all__ = ["LabelEntry", "Settings", "RunParams", "DataToken", "Preview", "Sites",
           "default_order", "STALE_HINT", "TOPOLOGY_METHODS", "KEEP_LABELS_METHODS"]

TOPOLOGY_METHODS = ("greedy", "minimal")  # the methods with a preserve_topology option
KEEP_LABELS_METHODS = ("paper", "greedy", "minimal")  # the methods with keep_topology
STALE_HINT = "out of date: Preview again"
# issue 14: the core's topology-keeping multi-label repair; the widget shows "keep every label
# in one piece" (ticked by default) when the core has it
MULTILABEL_TOPOLOGY_OPTIONS = ("keep_topology",)


def default_order(values):
    """The core's default order (non-zero labels ascending, then 0) of the sorted ``values``,
    from the core's own rule (:func:`wellcomposed._labels.order_values`)."""
    return order_values(list(values), (), object).tolist()


def _core_accepts(name):
    import inspect

    try:
        return name in inspect.signature(wc.repair_labels).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return False


@evented
@dataclass(eq=False)
class LabelEntry:
    """One label of the importance list (``locked`` changes are observed by the session)."""

    value: Any
    name: str = ""
    color: Optional[tuple] = None  # RGBA floats in [0, 1], None if unknown
    locked: bool = False
    c1: Optional[int] = None  # critical configurations of the label's own binary image
    c2: Optional[int] = None
    gained: Optional[int] = None  # voxels that became / left this label in the preview
    lost: Optional[int] = None

    @property
    def title(self):
        """``"17 Left-Hippocampus"``: value and name, as shown in summaries."""
        return f"{self.value} {self.name}".strip() if self.name else str(self.value)


@dataclass(frozen=True)
class Settings:
    """What the form sets."""

    method: str = "paper"
    seed: int = 0
    random_seed: bool = False  # draw a new seed for every Preview
    preserve_topology: bool = False
    keep_labels: bool = True  # issue 14 option (used only when the core offers it)


@dataclass(frozen=True)
class RunParams:
    """Everything a preview depends on, besides the data (compared with ``==``)."""

    method: str
    seed: Optional[int]
    preserve_topology: bool
    order: tuple
    locked: tuple
    binary: bool
    lead: tuple = ()
    keep_labels: Optional[bool] = None  # None: the core has no such option


@dataclass(frozen=True)
class DataToken:
    """Which data a result was computed from: ``layer.data`` itself and its edit version."""

    layer_id: int
    data_id: int
    version: int
    lead: tuple = ()


def _quiet(entry, **values):
    """Set count fields of a LabelEntry without one event per field (hundreds of labels):
    the session emits one ``changed`` for all of them."""
    for k, v in values.items():
        object.__setattr__(entry, k, v)


@dataclass
class Preview:
    """A finished preview, with what it was computed from."""

    job: PreviewJob
    outcome: PreviewResult
    params: RunParams
    token: DataToken
    invalid: Optional[str] = None  # set once something it depends on changed


@dataclass
class Sites:
    """The result of the last Find, with the data it was computed from."""

    job: FindJob
    result: FindResult
    token: DataToken
    invalid: Optional[str] = None


@dataclass
class _Undo:
    layer: Any
    kind: str  # "history" (napari Labels) or "values"
    payload: Any = None
