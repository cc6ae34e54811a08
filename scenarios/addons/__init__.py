"""The optional parts of a scenario, each an add-on protocol checked with ``isinstance``
(as :class:`~m3p2i_aip.core.scenario.BrakingWorld` is), with the types it carries and
what its users do for a scenario without it:

- :class:`PaperTable` (``table``): the results table beside the paper's; without it,
  success and time per case for the planner and every fixed plan (:func:`table_of`);
- :class:`SceneViewer` (``scene_view()``): what the renderers draw; without it, the
  rollout model at the State's qpos (:func:`scene_view_of`);
- :class:`SpeedCases` (``speed_cases()``): the states ``bench speed`` times; without
  it, the default case's start with the planner's first plan (:func:`speed_cases_of`);
- :class:`WorldExport` (``export_world()``): the world for a bridge written without
  this package; without it, ``m3p2i export world`` is refused (:func:`export_world_of`).

A scenario implements an add-on by having its member; nothing is registered.
"""

from .export import WorldExport, WorldFile, export_world_of
from .speed import SpeedCase, SpeedCases, speed_cases_of
from .table import Column, PaperTable, TableSpec, table_of
from .view import Marker, PoseFn, SceneView, SceneViewer, ViewCamera, copy_qpos, scene_view_of

__all__ = [
    "Column",
    "Marker",
    "PaperTable",
    "PoseFn",
    "SceneView",
    "SceneViewer",
    "SpeedCase",
    "SpeedCases",
    "TableSpec",
    "ViewCamera",
    "WorldExport",
    "WorldFile",
    "copy_qpos",
    "export_world_of",
    "scene_view_of",
    "speed_cases_of",
    "table_of",
]
