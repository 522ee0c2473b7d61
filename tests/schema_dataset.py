"""A small LeRobotDataset in the project's feature schema, for tests of the LeRobot lifecycle.

The frames are drawn, not random noise: each person is a coloured bar at its catalog box, and the target is the
person whose colour the instruction names, so a policy trained on it has a real (if simple) referring signal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_refertrack import schema
from lerobot_refertrack.perception.catalog import build_catalog, shuffle_catalog

COLOURS = {"red": (220, 30, 30), "blue": (30, 60, 220), "green": (30, 180, 60), "yellow": (230, 210, 40)}


def make_schema_dataset(
    root: Path,
    num_episodes: int = 3,
    frames_per_episode: int = 12,
    num_slots: int = 4,
    image_size: int = 64,
    fps: int = 10,
    seed: int = 0,
    use_videos: bool = True,
    qa_every: int = 0,
    qa_frames: int = 3,
) -> LeRobotDataset:
    """Writes ``num_episodes`` episodes; with ``qa_every > 0`` every ``qa_every``-th episode is a Refer-QA sample."""
    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(
        repo_id="local/refertrack_test",
        fps=fps,
        features=schema.dataset_features(num_slots, image_size, use_videos=use_videos),
        root=root,
        use_videos=use_videos,
    )
    names = list(COLOURS)
    for ep in range(num_episodes):
        is_qa = qa_every > 0 and ep % qa_every == qa_every - 1
        people = rng.choice(len(names), size=int(rng.integers(1, min(num_slots, len(names)) + 1)), replace=False)
        target = int(people[0]) if rng.random() > 0.15 else -1  # -1: the named person is absent
        named = (
            names[target]
            if target >= 0
            else names[int(rng.choice([i for i in range(len(names)) if i not in people]))]
            if len(people) < len(names)
            else names[int(people[0])]
        )
        task = (
            schema.REFER_QA_PROMPT.format(caption=f"the person in {named}")
            if is_qa
            else f"follow the person in {named}"
        )
        x0 = rng.uniform(0.1, 0.7, size=len(people))
        # a Refer-QA "episode" holds several questions about one image, as the real synthesis does (qa_frames)
        frames = qa_frames if is_qa else frames_per_episode
        for t in range(frames):
            img = np.full((image_size, image_size, 3), 90, dtype=np.uint8)
            boxes = []
            for j, p in enumerate(people):
                x = np.clip(x0[j] + 0.01 * t, 0.0, 0.8)
                box = np.array([x, 0.3, x + 0.12, 0.9]) * image_size
                c0, r0, c1, r1 = box.astype(int)
                img[r0:r1, c0:c1] = COLOURS[names[p]]
                boxes.append(box)
            cat = build_catalog(np.array(boxes), (image_size, image_size), num_slots, track_ids=np.array(people))
            cat = shuffle_catalog(cat, np.random.default_rng([seed, ep, t]))
            slot = cat.slot_of_track(target) if target >= 0 else num_slots
            box = cat.boxes[slot] if slot < num_slots else np.zeros(4, np.float32)
            attrs = np.full(len(schema.ATTRIBUTES), -1, dtype=np.int64)
            if target >= 0:
                attrs[0] = (
                    schema.ATTRIBUTES["top_color"].index(named) if named in schema.ATTRIBUTES["top_color"] else -1
                )
            action = np.zeros(3, np.float32) if is_qa else np.array([0.5, 0.0, 0.2 * (box[0] - 0.4)], np.float32)
            ds.add_frame(
                {
                    schema.IMAGE_KEY: img,
                    schema.STATE_KEY: np.zeros(3, np.float32),
                    schema.CATALOG_BOXES_KEY: schema.catalog_boxes_flat(cat.boxes),
                    schema.CATALOG_VALID_KEY: cat.valid,
                    schema.CATALOG_TRACK_ID_KEY: cat.track_id,
                    schema.TARGET_SLOT_KEY: np.array([slot], np.int64),
                    schema.TARGET_BOX_KEY: box.astype(np.float32),
                    schema.TARGET_ATTRS_KEY: attrs,
                    schema.TVBI_BOX_KEY: np.zeros(4, np.float32) if is_qa else box.astype(np.float32),
                    schema.FREE_SPACE_KEY: np.full(schema.FREE_SPACE_COLUMNS, -1.0 if is_qa else 2.0, np.float32),
                    schema.SAMPLE_IS_QA_KEY: np.array([float(is_qa)], np.float32),
                    schema.ACTION_KEY: action,
                    "task": task,
                }
            )
        ds.save_episode()
    ds.finalize()
    return ds
