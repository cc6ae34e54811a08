"""``m3p2i export world <scenario> --case C --seed N -o FILE``: one episode's world as MJCF.

For a bridge written without this package (``examples/minimal_bridge.py``, or
one in another language): the scenario's world model (``export_world_of``)
with the episode's start applied as the keyframe ``m3p2i.start``, and in the
model's ``<custom>`` section what such a bridge needs to publish States and
answer resets (MuJoCo reads them as ``model.text(...)`` / ``model.numeric(...)``):

==================================  =======  ===========================================
custom element                      type     meaning
==================================  =======  ===========================================
``m3p2i.scenario``                  text     scenario name (the State's ``scenario``)
``m3p2i.case``                      text     the case (a reset must ask for it)
``m3p2i.seed``                      numeric  the seed (a reset must ask for it)
``m3p2i.schema_version``            numeric  the wire contract's version
``m3p2i.ctrl_hold``                 numeric  (nu,) command that holds the robot
``m3p2i.control_period``            numeric  the controller's period, s: the bridge puts
                                             the first State of each such period of sim
                                             time on ``state/paced`` too
``m3p2i.extra.<name>``              numeric  a State extra that stays constant
``m3p2i.qpos_extra.<name>``         numeric  ``start stop``: a State extra = qpos[start:stop]
``m3p2i.note.<i>``                  text     what the file's world leaves out
==================================  =======  ===========================================

A bridge steps the model with ``mj_step`` at its timestep, ``data.ctrl`` the
command; a State is ``qpos``, ``qvel`` and the extras above. Prints one JSON
line (path, sizes, extras, notes); exit 2 on a bad scenario, case or option.
"""

from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import mujoco
import numpy as np

from ..core.scenario import FieldError, Scenario
from ..scenarios.addons import WorldFile, export_world_of
from ..schemas.version import SCHEMA_VERSION
from .errors import UsageError
from .run import episode_request
from .scenario_args import ScenarioFlags, add_scenario_flags, known_scenario, scenario_help

__all__ = ["START_KEY", "add_export_args", "cmd_export", "world_mjcf"]

#: The keyframe that holds the start.
START_KEY = "m3p2i.start"


def add_export_args(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], scenario: Scenario | None
) -> ScenarioFlags | None:
    """``m3p2i export world ...`` (with the scenario's episode options when it is known)."""
    ex = sub.add_parser("export", help="a scenario's world for a bridge outside this package")
    esub = ex.add_subparsers(dest="export", required=True)
    w = esub.add_parser(
        "world",
        help="the world model with an episode's start, as MJCF (keyframe m3p2i.start)",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    w.add_argument("scenario", help=scenario_help())
    default = f" (default {scenario.default_case})" if scenario else ""
    w.add_argument("--case", default=None, help=f"the episode's case{default}")
    w.add_argument("--seed", type=int, default=0, help="the episode's seed")
    w.add_argument("-o", "--out", type=Path, required=True, help="the MJCF file to write")
    if scenario is None:
        return None
    return add_scenario_flags(w, scenario, observer=False)


def _numbers(values: Iterable[float]) -> str:
    return " ".join(repr(float(v)) for v in values)


def _section(root: ET.Element, tag: str) -> ET.Element:
    found = root.find(tag)
    return found if found is not None else ET.SubElement(root, tag)


def world_mjcf(wf: WorldFile, scenario: str, case: str, seed: int, control_period: float) -> str:
    """The MJCF text of ``wf`` with its start as keyframe :data:`START_KEY` and the custom
    elements of the module docstring."""
    root = ET.fromstring(wf.mjcf)
    custom = _section(root, "custom")
    ET.SubElement(custom, "text", name="m3p2i.scenario", data=scenario)
    ET.SubElement(custom, "text", name="m3p2i.case", data=case)
    ET.SubElement(custom, "numeric", name="m3p2i.seed", data=str(seed))
    ET.SubElement(custom, "numeric", name="m3p2i.schema_version", data=str(SCHEMA_VERSION))
    ET.SubElement(custom, "numeric", name="m3p2i.ctrl_hold", data=_numbers(wf.ctrl_hold))
    ET.SubElement(custom, "numeric", name="m3p2i.control_period", data=repr(control_period))
    for name, value in wf.constants.items():
        flat = np.asarray(value, dtype=np.float64).reshape(-1)
        ET.SubElement(custom, "numeric", name=f"m3p2i.extra.{name}", data=_numbers(flat))
    for name, (start, stop) in wf.qpos_extras.items():
        ET.SubElement(custom, "numeric", name=f"m3p2i.qpos_extra.{name}", data=f"{start} {stop}")
    for i, note in enumerate(wf.notes):
        ET.SubElement(custom, "text", name=f"m3p2i.note.{i}", data=note)
    key = {"name": START_KEY, "time": "0", "qpos": _numbers(wf.qpos), "qvel": _numbers(wf.qvel)}
    if np.asarray(wf.mocap_pos).size:
        key["mpos"] = _numbers(np.asarray(wf.mocap_pos).reshape(-1))
        key["mquat"] = _numbers(np.asarray(wf.mocap_quat).reshape(-1))
    ET.SubElement(_section(root, "keyframe"), "key", key)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _check(text: str, wf: WorldFile) -> mujoco.MjModel:
    """The model of ``text``, its start checked against ``wf`` (AssertionError if not)."""
    model = mujoco.MjModel.from_xml_string(text)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(START_KEY).id)
    assert np.allclose(data.qpos, wf.qpos) and np.allclose(data.qvel, wf.qvel), "start differs"
    return model


def cmd_export(args: argparse.Namespace, flags: ScenarioFlags | None) -> int:
    """Write the world file; print what it holds as one JSON line."""
    if flags is None:
        known_scenario(args.scenario)
        raise UsageError("scenario", f"cannot read the options of {args.scenario!r}")
    scenario = flags.scenario
    request = episode_request(scenario, args.case, args.seed, flags.episode_options(args))
    try:
        wf = export_world_of(scenario, request)
    except FieldError as exc:
        raise UsageError(exc.field, exc.reason) from None
    text = world_mjcf(
        wf, scenario.name, request.case, request.seed, float(scenario.cfg.control_period)
    )
    model = _check(text, wf)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UsageError("out", f"cannot write {str(args.out)!r}: {exc.strerror or exc}") from None
    extras = sorted([*wf.constants, *wf.qpos_extras])
    print(json.dumps({
        "path": str(args.out), "scenario": scenario.name, "case": request.case,
        "seed": request.seed, "nq": model.nq, "nv": model.nv, "nu": model.nu,
        "timestep": model.opt.timestep, "extras": extras, "notes": list(wf.notes),
    }))  # fmt: skip
    return 0
