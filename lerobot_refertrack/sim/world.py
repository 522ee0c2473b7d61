"""The MuJoCo side of ``evt_track``: one model built once, re-dressed per episode, and the two renders per step.

The model reserves a pool of wall and furniture boxes and ``max_humans`` articulated people (mocap roots with hip and
shoulder hinges); a new episode only rewrites geom sizes, positions and colours, so the renderers and buffers are made
once. Each frame is rendered twice from the robot's camera: RGB, and segmentation (geom ids), from which the
ground-truth person boxes and visible-pixel counts are computed (occlusion-aware). Nothing here steps physics: the
people and the robot are kinematic.
"""

from __future__ import annotations

import os

# MUJOCO_GL is chosen in sim/__init__.py (sim/_gl.py), which always runs before this module.
import mujoco
import numpy as np

from lerobot_refertrack.sim.humans import LIMB_PARTS, LIMBS, PART_TYPES, ROOT_PARTS, BodyGeometry
from lerobot_refertrack.sim.scene import Scene, SceneConfig
from lerobot_refertrack.sim.state import Detections

HIDDEN_Z = -50.0  # unused people are parked this far below the floor


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def build_mjcf(max_humans: int, scene_cfg: SceneConfig, image_size: int, camera_height: float, hfov_deg: float) -> str:
    """The MJCF text of the reusable model."""
    g = []
    for i in range(scene_cfg.max_walls):
        g.append(f'<geom name="wall{i}" type="box" size="0.1 0.1 0.1" pos="0 0 {HIDDEN_Z}" rgba="0 0 0 0"/>')
    for i in range(scene_cfg.max_furniture):
        g.append(f'<geom name="furn{i}" type="box" size="0.1 0.1 0.1" pos="0 0 {HIDDEN_Z}" rgba="0 0 0 0"/>')
    people = []
    for h in range(max_humans):
        parts = [
            f'<geom name="p{h}_{n}" type="{PART_TYPES[n]}" size="0.05 0.05 0.05" rgba="0 0 0 0"/>' for n in ROOT_PARTS
        ]
        for limb in LIMBS:
            sub = "".join(
                f'<geom name="p{h}_{n}" type="{PART_TYPES[n]}" size="0.05 0.05 0.05" rgba="0 0 0 0"/>'
                for n in LIMB_PARTS[limb]
            )
            parts.append(f'<body name="p{h}_{limb}"><joint name="p{h}_{limb}" type="hinge" axis="0 1 0"/>{sub}</body>')
        people.append(f'<body name="p{h}" mocap="true" pos="0 0 {HIDDEN_Z}">{"".join(parts)}</body>')
    return f"""
<mujoco model="evt_track">
  <compiler angle="radian"/>
  <option timestep="0.1"/>
  <statistic extent="1" center="0 0 1"/>
  <default><geom contype="0" conaffinity="0" density="100"/></default>
  <visual>
    <global offwidth="{image_size}" offheight="{image_size}" fovy="{hfov_deg}"/>
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="6" numquads="1"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.02" zfar="40"/>
  </visual>
  <asset><material name="ceiling" rgba="0.92 0.92 0.9 1" emission="0.6"/></asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="false" pos="0 0 6" dir="0.3 0.2 -1" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="30 30 10" pos="0 0 0" rgba="0.7 0.68 0.62 1"/>
    <geom name="ceiling" type="box" size="30 30 0.05" pos="0 0 {scene_cfg.wall_height_m + 0.05}"
          material="ceiling"/>
    {"".join(g)}
    {"".join(people)}
    <body name="robot" mocap="true" pos="0 0 0">
      <camera name="front" pos="0 0 {camera_height}" xyaxes="0 -1 0 0 0 1" fovy="{hfov_deg}"/>
    </body>
  </worldbody>
</mujoco>"""


class World:
    """The reusable model, its data, and the RGB + segmentation renderers of the robot's front camera."""

    def __init__(
        self,
        image_size: int,
        max_humans: int = 8,
        scene_cfg: SceneConfig = SceneConfig(),
        camera_height: float = 1.2,
        hfov_deg: float = 90.0,
    ) -> None:
        self.image_size = image_size
        self.max_humans = max_humans
        self.scene_cfg = scene_cfg
        self.model = mujoco.MjModel.from_xml_string(
            build_mjcf(max_humans, scene_cfg, image_size, camera_height, hfov_deg)
        )
        m = self.model
        # geoms are moved at run time: never let kinematics assume a geom sits at its body's frame
        m.geom_sameframe[:] = 0
        self.data = mujoco.MjData(m)
        gid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
        self.wall_ids = np.array([gid(f"wall{i}") for i in range(scene_cfg.max_walls)])
        self.furn_ids = np.array([gid(f"furn{i}") for i in range(scene_cfg.max_furniture)])
        self.floor_id = gid("floor")
        self.part_ids = [{n: gid(f"p{h}_{n}") for n in PART_TYPES} for h in range(max_humans)]
        self.limb_body_ids = [
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"p{h}_{limb}") for limb in LIMBS]
            for h in range(max_humans)
        ]
        self.qpos_adr = np.array(
            [
                [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"p{h}_{limb}")] for limb in LIMBS]
                for h in range(max_humans)
            ]
        )
        self.mocap_ids = np.array(
            [m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"p{h}")] for h in range(max_humans)]
        )
        self.robot_mocap = m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot")]
        self.camera_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "front")
        # geom id -> person slot (-1: not a person); index 0 is the background (objid -1)
        self.geom_person = np.full(m.ngeom + 1, -1, dtype=np.int64)
        for h in range(max_humans):
            for g_ in self.part_ids[h].values():
                self.geom_person[g_ + 1] = h
        try:
            self.rgb_renderer = mujoco.Renderer(m, image_size, image_size)
            self.seg_renderer = mujoco.Renderer(m, image_size, image_size)
        except Exception as err:  # mujoco.FatalError when no GL context could be made
            raise RuntimeError(
                f"MuJoCo could not create an offscreen GL context with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: "
                f"{err}. Set MUJOCO_GL=egl (or osmesa) before anything imports mujoco."
            ) from err
        self.seg_renderer.enable_segmentation_rendering()
        self.rgb = np.zeros((image_size, image_size, 3), dtype=np.uint8)  # (H, W, 3) reused frame buffer
        self.seg = np.zeros((image_size, image_size, 2), dtype=np.int32)  # (H, W, 2) reused (objid, objtype)
        self.person_ids = np.full(max_humans, -1, dtype=np.int64)  # slot -> person id for this episode
        self.target_slot = -1

    # -- episode setup ------------------------------------------------------------------------------------------
    def load_scene(self, scene: Scene, rng: np.random.Generator) -> None:
        """Writes the scene's walls and furniture into the box pool, with random wall/floor/furniture colours."""
        m = self.model
        wall_rgb = np.array([0.86, 0.84, 0.8]) + rng.uniform(-0.12, 0.08, 3)
        m.geom_rgba[self.floor_id] = np.r_[np.array([0.62, 0.56, 0.48]) + rng.uniform(-0.15, 0.15, 3), 1.0]
        for ids, boxes, base in ((self.wall_ids, scene.walls, None), (self.furn_ids, scene.furniture, "furn")):
            for k, g_ in enumerate(ids):
                if k < len(boxes):
                    b = boxes[k]
                    m.geom_pos[g_] = b.center
                    m.geom_size[g_] = b.half
                    rgb = wall_rgb if base is None else np.clip(rng.uniform(0.2, 0.8, 3), 0, 1)
                    m.geom_rgba[g_] = np.r_[np.clip(rgb, 0, 1), 1.0]
                else:
                    m.geom_pos[g_] = (0, 0, HIDDEN_Z)
                    m.geom_rgba[g_] = 0.0

    def dress(self, slot: int, person_id: int, geom: BodyGeometry) -> None:
        """Applies a person's body geometry (sizes, positions, colours) to model slot ``slot``."""
        m = self.model
        for name, part in geom.parts.items():
            g_ = self.part_ids[slot][name]
            m.geom_pos[g_] = part.pos
            m.geom_size[g_] = part.size
            m.geom_rgba[g_] = part.rgba
            m.geom_quat[g_] = part.quat
        for limb, bid in zip(LIMBS, self.limb_body_ids[slot]):
            m.body_pos[bid] = geom.limb_pos[limb]
        self.person_ids[slot] = person_id

    def hide(self, slot: int) -> None:
        """Parks slot ``slot`` below the floor with every part transparent (not drawn at all)."""
        for g_ in self.part_ids[slot].values():
            self.model.geom_rgba[g_] = 0.0
        self.data.mocap_pos[self.mocap_ids[slot]] = (0.0, 0.0, HIDDEN_Z)
        self.person_ids[slot] = -1

    # -- per step -----------------------------------------------------------------------------------------------
    def set_person_pose(self, slot: int, xy: np.ndarray, yaw: float, angles: np.ndarray) -> None:
        self.data.mocap_pos[self.mocap_ids[slot]] = (xy[0], xy[1], 0.0)
        self.data.mocap_quat[self.mocap_ids[slot]] = _yaw_quat(yaw)
        self.data.qpos[self.qpos_adr[slot]] = angles

    def set_robot_pose(self, xy: np.ndarray, yaw: float) -> None:
        self.data.mocap_pos[self.robot_mocap] = (xy[0], xy[1], 0.0)
        self.data.mocap_quat[self.robot_mocap] = _yaw_quat(yaw)

    def render(self, target_id: int, min_visible_px: int) -> tuple[np.ndarray, Detections]:
        """The RGB frame (H, W, 3) uint8 (a reused buffer: copy to keep) and the ground-truth detections."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self.rgb_renderer.update_scene(self.data, self.camera_id)
        self.rgb_renderer.render(out=self.rgb)
        self.seg_renderer.update_scene(self.data, self.camera_id)
        self.seg_renderer.render(out=self.seg)
        return self.rgb, self.detect(target_id, min_visible_px)

    def detect(self, target_id: int, min_visible_px: int) -> Detections:
        """Boxes and visible-pixel counts of each person slot from the last segmentation render."""
        objid, objtype = self.seg[..., 0], self.seg[..., 1]
        is_geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
        slot_img = np.where(is_geom, self.geom_person[objid + 1], -1)  # (H, W) person slot or -1
        counts = np.bincount(slot_img[slot_img >= 0], minlength=self.max_humans)
        boxes, ids, vis = [], [], []
        for slot in np.flatnonzero(counts >= max(1, min_visible_px)):
            mask = slot_img == slot
            rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            # the render's row 0 is the top of the image
            boxes.append((cols[0], rows[0], cols[-1] + 1, rows[-1] + 1))
            ids.append(self.person_ids[slot])
            vis.append(counts[slot])
        ids_arr = np.array(ids, dtype=np.int64)
        return Detections(
            boxes_px=np.array(boxes, dtype=np.float32).reshape(-1, 4),
            ids=ids_arr,
            visible_px=np.array(vis, dtype=np.int64),
            is_target=ids_arr == target_id,
            image_wh=(self.image_size, self.image_size),
        )

    def visible_px_of(self, person_id: int) -> int:
        """Visible pixels of ``person_id`` in the last segmentation render (0 when hidden), below any threshold."""
        slots = np.flatnonzero(self.person_ids == person_id)
        if not slots.size:
            return 0
        objid, objtype = self.seg[..., 0], self.seg[..., 1]
        is_geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
        return int((is_geom & (self.geom_person[objid + 1] == slots[0])).sum())

    def close(self) -> None:
        for r in (self.rgb_renderer, self.seg_renderer):
            r.close()
