"""Robot models: the built-in PUMA 560, the Franka Panda, any URDF.

`load_robot` is the one entry point; `BUILTIN_ROBOTS` lists the names it
resolves without a path.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
from pathlib import Path
from xml.etree import ElementTree

import pinocchio as pin

from torqueopt_cli.core.robots.model import TASKS, Robot, RobotTerms
from torqueopt_cli.core.robots.puma560 import TIP_FRAME as PUMA_TIP_FRAME
from torqueopt_cli.core.robots.puma560 import build_puma560
from torqueopt_cli.exceptions import RobotError

__all__ = [
    "BUILTIN_ROBOTS",
    "Robot",
    "RobotTerms",
    "TASKS",
    "file_sha256",
    "input_files",
    "input_hashes",
    "load_robot",
    "panda_urdf",
]

BUILTIN_ROBOTS = {
    "puma560": "PUMA 560 with a long tool (Zhang & Wang), built from DH, 6 DOF",
    "panda": "Franka Emika Panda arm from example-robot-data, 7 DOF",
}
PANDA_TIP_FRAME = "panda_link8"


def panda_urdf() -> Path:
    """Path of the Panda URDF shipped in the ``example-robot-data`` wheel."""
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError as exc:
        raise RobotError(
            "robot.name", "'panda' needs example-robot-data: pip install example-robot-data"
        ) from exc
    for f in files:
        if str(f).endswith("panda_description/urdf/panda.urdf"):
            return Path(f.locate()).resolve()
    raise RobotError("robot.name", "example-robot-data is installed but has no panda.urdf")


def input_files(name_or_path: str | Path) -> list[Path]:
    """The files `load_robot` reads for a robot: its URDF (none for the PUMA 560).

    Meshes are not read (the dynamics come from the URDF's inertial elements).
    """
    key = str(name_or_path)
    if key == "puma560":
        return []
    if key == "panda":
        return [panda_urdf()]
    return [Path(key)]


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's content (hex).

    Raises:
        RobotError: The file cannot be read.
    """
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise RobotError(str(path), f"cannot read ({exc.strerror or exc})") from None
    return digest.hexdigest()


def input_hashes(name_or_path: str | Path, cache: dict[str, str] | None = None) -> dict[str, str]:
    """The files a robot is loaded from (`input_files`) → SHA-256 of their content.

    Args:
        name_or_path: As for `load_robot` (a URDF path as it will be opened).
        cache: Hashes already computed, by path (filled here).
    """
    cache = {} if cache is None else cache
    out = {}
    for f in input_files(name_or_path):
        key = str(f)
        if key not in cache:
            cache[key] = file_sha256(f)
        out[key] = cache[key]
    return out


def _load_urdf(path: Path, where: str) -> pin.Model:
    if path.is_dir():
        raise RobotError(where, "is a folder, not a URDF file", str(path))
    if not path.is_file():
        raise RobotError(where, "URDF file does not exist", str(path))
    try:  # not XML: said here (urdfdom prints its reason as lines of its own on stderr)
        ElementTree.parse(path)
    except ElementTree.ParseError as exc:
        raise RobotError(
            where, f"cannot parse URDF: not well-formed XML ({exc})", str(path)
        ) from None
    except OSError as exc:
        raise RobotError(where, f"cannot read URDF ({exc.strerror or exc})", str(path)) from None
    try:
        model = pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # Pinocchio raises plain ValueError/RuntimeError
        raise RobotError(
            where, f"cannot parse URDF: {str(exc).splitlines()[0]}", str(path)
        ) from None
    return model


def _lock_fingers(model: pin.Model) -> pin.Model:
    """Lock the Panda's finger joints so that only the 7 arm joints remain."""
    locked = [model.getJointId(n) for n in model.names if "finger" in n]
    if not locked:
        return model
    q0 = pin.neutral(model)
    return pin.buildReducedModel(model, locked, q0)


def load_robot(
    name_or_path: str | Path,
    tip_frame: str | None = None,
    task: str = "position",
    rotor_inertia: bool = True,
) -> Robot:
    """Load a robot by built-in name or URDF path.

    Args:
        name_or_path: ``"puma560"``, ``"panda"`` or the path of a URDF file.
        tip_frame: Operational frame of the task; defaults to the tool tip of a
            built-in robot, required for a URDF.
        task: ``"position"`` (m = 3) or ``"pose"`` (m = 6).
        rotor_inertia: PUMA 560 only: include the reflected rotor inertia Jm·G².

    Returns:
        The robot.

    Raises:
        RobotError: Unknown name, missing/invalid URDF, unknown tip frame.
    """
    key = str(name_or_path)
    if key == "puma560":
        return Robot(build_puma560(rotor_inertia), tip_frame or PUMA_TIP_FRAME, task, "puma560")
    if key == "panda":
        model = _lock_fingers(_load_urdf(panda_urdf(), "robot.name"))
        return Robot(model, tip_frame or PANDA_TIP_FRAME, task, "panda")
    path = Path(key)
    if path.suffix.lower() != ".urdf" and not path.exists():
        raise RobotError(
            "robot.name",
            f"unknown robot; built-in: {', '.join(BUILTIN_ROBOTS)}, or the path of a .urdf file",
            key,
        )
    if tip_frame is None:
        raise RobotError("robot.tip_frame", "required when the robot is a URDF file")
    model = _load_urdf(path, "robot.name")
    return Robot(model, tip_frame, task, path.stem)
