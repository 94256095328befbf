"""Build the MuJoCo model of one robot on one terrain.

The robot comes from :func:`hyperpolicy.morphology.mjcf.to_mjcf` (UNIMAL template defaults, no floor);
the terrain adds its geoms/assets to the same XML tree (``xml.etree``), and the merged document is
compiled once. :func:`place_on_terrain` then lifts the robot in the compiled model so that its lowest
point sits ``clearance`` above the terrain at the start.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from hyperpolicy.envs.locomotion.terrain import Terrain
from hyperpolicy.morphology.mjcf import to_mjcf
from hyperpolicy.morphology.tree import Morphology, MorphologyError


def scene_xml(morph: Morphology, terrain: Terrain, timestep: float = 0.005) -> str:
    """The robot merged with ``terrain`` as one MJCF document."""
    root = ET.fromstring(to_mjcf(morph))
    option = root.find("option")
    if option is None:
        option = ET.SubElement(root, "option")
    option.set("timestep", repr(float(timestep)))
    asset = root.find("asset")
    if asset is None:
        asset = ET.SubElement(root, "asset")
    world = root.find("worldbody")
    ET.SubElement(world, "light", name="terrain/light", directional="true", pos="0 0 5", dir="0 0 -1")
    ET.SubElement(world, "camera", name="track", mode="trackcom", pos="0 -4 2", xyaxes="1 0 0 0 0.45 0.9")
    terrain.add_to_scene(world, asset)
    add_state_sensors(root, morph)
    return ET.tostring(root, encoding="unicode")


STATE_SENSORS = ("framepos", "framelinvel", "frameangvel", "framequat")  # 3 + 3 + 3 + 4 = 13 per limb


def add_state_sensors(root: ET.Element, morph: Morphology) -> None:
    """Per limb, in limb order: body-frame position, linear and angular velocity (world frame, at the
    body origin) and orientation -- the 13 limb values of the proprioceptive state, so MuJoCo writes
    them contiguously into ``data.sensordata`` and the env reads them with one slice."""
    sensor = root.find("sensor")
    if sensor is None:
        sensor = ET.SubElement(root, "sensor")
    for limb in morph.limbs:
        for kind in STATE_SENSORS:
            ET.SubElement(sensor, kind, name=f"state/{limb.name}/{kind}", objtype="xbody", objname=limb.name)


def state_sensor_slice(model: mujoco.MjModel, morph: Morphology) -> slice:
    """The slice of ``data.sensordata`` holding the (n_limbs * 13) state sensors, in state order."""
    first = mujoco.mj_name2id(
        model, mujoco.mjtObj.mjOBJ_SENSOR, f"state/{morph.limbs[0].name}/{STATE_SENSORS[0]}"
    )
    adr = int(model.sensor_adr[first])
    n = 13 * morph.num_limbs
    ids = first + np.arange(len(STATE_SENSORS) * morph.num_limbs)
    if (
        model.sensor_adr[ids] - adr != np.cumsum(np.r_[0, model.sensor_dim[ids][:-1]])
    ).any():  # pragma: no cover
        raise RuntimeError("state sensors are not contiguous in sensordata")
    return slice(adr, adr + n)


def build_scene(
    morph: Morphology, terrain: Terrain, timestep: float = 0.005, clearance: float = 0.02
) -> mujoco.MjModel:
    """Compile the scene and lift the robot onto the terrain. Raises MorphologyError naming the robot."""
    xml = scene_xml(morph, terrain, timestep)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise MorphologyError(
            morph.metadata.get("source", morph.name), f"MuJoCo cannot compile the scene: {e}"
        ) from e
    terrain.bind(model)
    place_on_terrain(model, morph, terrain, clearance)
    return model


def _lowest_clearance(
    model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray, terrain: Terrain
) -> float:
    """min over the robot's geoms of (lowest point - terrain height under it)."""
    pts, radii = [], []
    for g in geoms:
        t = int(model.geom_type[g])
        c, mat, size = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
        if t == mujoco.mjtGeom.mjGEOM_SPHERE:
            pts.append(c)
            radii.append(size[0])
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            for s in (-1.0, 1.0):
                pts.append(c + s * size[1] * mat[:, 2])
                radii.append(size[0])
        else:  # corners of the geom's bounding box
            centre, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
            for corner in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T:
                pts.append(c + mat @ (centre + corner * half))
                radii.append(0.0)
    pts = np.array(pts)
    return float(np.min(pts[:, 2] - np.array(radii) - terrain.height(pts[:, 0], pts[:, 1])))


def place_on_terrain(model: mujoco.MjModel, morph: Morphology, terrain: Terrain, clearance: float) -> None:
    """Shift the torso (its free joint's qpos0, or its body pos for planar/fixed roots) vertically."""
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, morph.torso.name)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    robot_bodies = np.flatnonzero(model.body_rootid == model.body_rootid[torso])
    geoms = np.flatnonzero(np.isin(model.geom_bodyid, robot_bodies))
    dz = clearance - _lowest_clearance(model, data, geoms, terrain)
    model.body_pos[torso, 2] += dz
    if morph.root_type == "free":
        jnt = int(model.body_jntadr[torso])
        model.qpos0[model.jnt_qposadr[jnt] + 2] += dz
