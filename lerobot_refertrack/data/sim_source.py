"""Refer-QA people and backgrounds rendered by the ``evt_track`` simulator, captioned from their attributes.

Person ``i`` has attributes (and skin, hair, accessory colours) drawn from ``rng(seed, i)``, so an index is an
identity. Its crop is a render of that person alone, standing 1.5-2.5 m in front of the robot's camera in one of
``num_scenes`` generated scenes, cut to the person's visible pixels (with its segmentation mask). A background is a
render of a scene from a random free pose with nobody in it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_refertrack.data.captions import caption_from_attributes
from lerobot_refertrack.data.episode import attribute_ids
from lerobot_refertrack.data.sources import PersonCrop


@dataclass
class SimSourceConfig:
    seed: int = 0  # seed of people, scenes and poses
    render_size: int = 256  # side of the renders the crops are cut from (px)
    num_scenes: int = 8  # distinct generated scenes used for people and backgrounds
    num_persons: int = 1_000_000  # identities available (index range)
    distance_range: tuple[float, float] = (1.5, 2.5)  # person distance in front of the camera (m)
    min_person_px: int = 400  # a render with fewer visible person pixels is retried
    pose_tries: int = 100  # random poses tried before giving up (an error)


class SimPersonSource:
    """A ``PersonSource`` backed by the simulator's renderer (see module docstring)."""

    def __init__(self, config: SimSourceConfig | None = None, seed: int | None = None) -> None:
        from lerobot_refertrack.sim.world import World

        self.config = config or SimSourceConfig()
        if seed is not None:
            self.config = SimSourceConfig(**{**self.config.__dict__, "seed": seed})
        self.world = World(self.config.render_size, max_humans=1)
        self.num_persons = self.config.num_persons
        self.num_backgrounds = 10 * self.config.num_scenes
        self._scenes: dict[int, object] = {}
        self._loaded = -1

    def _scene(self, s: int):
        from lerobot_refertrack.sim.scene import generate_scene

        if s not in self._scenes:
            self._scenes[s] = generate_scene(np.random.default_rng([self.config.seed, s, 101]))
        if self._loaded != s:
            self.world.load_scene(self._scenes[s], np.random.default_rng([self.config.seed, s, 103]))
            self._loaded = s
        return self._scenes[s]

    def _free_pose(self, scene, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        free = np.argwhere(scene.free_component)  # (F, 2) (row, col)
        rc = free[int(rng.integers(len(free)))]
        return scene.grid.cell_to_world(rc), float(rng.uniform(-np.pi, np.pi))

    def identity(self, index: int) -> int:
        return int(index)

    def attributes_of(self, index: int) -> np.ndarray:
        """Person ``index``'s ``(A,)`` attribute ids, without rendering (the first draws of its look)."""
        from lerobot_refertrack.sim.humans import sample_attributes

        return attribute_ids(sample_attributes(np.random.default_rng([self.config.seed, int(index), 7])))

    def person(self, index: int, rng: np.random.Generator) -> PersonCrop:
        import mujoco

        from lerobot_refertrack.sim.humans import HAIR_COLORS, SKIN_TONES, body_geometry, sample_attributes
        from lerobot_refertrack.sim.scene import line_of_sight

        c = self.config
        look = np.random.default_rng([c.seed, int(index), 7])  # the identity: same look every time
        attrs = sample_attributes(look)  # the first draws of the look: attributes_of(index) repeats them
        skin = tuple(float(v) for v in SKIN_TONES[int(look.integers(len(SKIN_TONES)))])
        hair = tuple(float(v) for v in HAIR_COLORS[int(look.integers(len(HAIR_COLORS)))])
        accessory = tuple(float(v) for v in look.uniform(0.1, 0.9, 3))
        self.world.dress(0, int(index), body_geometry(attrs, skin, hair, accessory))
        scene = self._scene(int(rng.integers(c.num_scenes)))
        for _ in range(c.pose_tries):
            robot_xy, yaw = self._free_pose(scene, rng)
            d = rng.uniform(*c.distance_range)
            xy = robot_xy + d * np.array([np.cos(yaw), np.sin(yaw)])
            cell = scene.grid.world_to_cell(xy)
            if not scene.grid.in_bounds(cell) or not scene.free_component[cell[0], cell[1]]:
                continue
            if not line_of_sight(robot_xy, xy, scene.grid):
                continue
            self.world.set_robot_pose(robot_xy, yaw)
            self.world.set_person_pose(0, xy, float(rng.uniform(-np.pi, np.pi)), np.zeros(self.world.qpos_adr.shape[1]))
            rgb, det = self.world.render(target_id=int(index), min_visible_px=c.min_person_px)
            if not len(det.ids):
                continue
            x1, y1, x2, y2 = (int(v) for v in det.boxes_px[0])
            objid, objtype = self.world.seg[..., 0], self.world.seg[..., 1]
            mask = (objtype == int(mujoco.mjtObj.mjOBJ_GEOM)) & (self.world.geom_person[objid + 1] == 0)  # (H, W)
            ids = attribute_ids(attrs)
            return PersonCrop(
                rgb=rgb[y1:y2, x1:x2].copy(),
                mask=mask[y1:y2, x1:x2].copy(),
                caption=caption_from_attributes(ids, rng),
                attributes=ids,
            )
        raise RuntimeError(f"no pose showing person {index} found in {c.pose_tries} tries")

    def background(self, index: int, rng: np.random.Generator) -> np.ndarray:
        scene = self._scene(int(index) % self.config.num_scenes)
        self.world.hide(0)
        robot_xy, yaw = self._free_pose(scene, rng)
        self.world.set_robot_pose(robot_xy, yaw)
        rgb, _ = self.world.render(target_id=-1, min_visible_px=1)
        return rgb.copy()

    def close(self) -> None:
        self.world.close()
